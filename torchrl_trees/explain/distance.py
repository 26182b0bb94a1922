"""Distance to the hyperplanes along one episode (the paper's Figures 5-7).

One panel per split node: the signed distance ``(w·x - t) / ‖w‖`` of each step's observation
(positive: the node sends it right). Big dots: the node is on the observation's path (active),
coloured by the action the tree took; small grey dots: the node is not on the path. A node whose
active distances settle near 0 keeps the system on its hyperplane ("equilibrium node"); one that
keeps crossing far from it switches actions to pump energy ("swing-up node").
"""

from __future__ import annotations

import math

import torch
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from torchrl_trees.envs import EnvSpec
from torchrl_trees.explain._style import CONTINUOUS_CMAP, action_cmap, action_range, figure
from torchrl_trees.explain.routing import hyperplane_distance, node_paths
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.modules.export import visible_nodes

__all__ = ["plot_distances", "split_nodes"]


def split_nodes(tree: ObliqueTree, max_nodes: int | None = None) -> list[int]:
    """The real split nodes of ``tree`` in breadth-first order (the first ``max_nodes`` of them)."""
    nodes = sorted(v.index for v in visible_nodes(tree) if not v.is_leaf)
    return nodes if max_nodes is None else nodes[:max_nodes]


def plot_distances(tree: ObliqueTree, spec: EnvSpec, observations: torch.Tensor, actions: torch.Tensor,
                   title: str, max_nodes: int = 7) -> Figure:
    """Distance plots of the first ``max_nodes`` split nodes over one episode.

    Args:
        tree: the tree.
        spec: its environment.
        observations: the episode's observations ``[L, D]`` (step order).
        actions: the tree's actions there, int64 ``[L]`` or float ``[L, A]``.
        title: the figure title.
        max_nodes: at most this many nodes (breadth-first) get a panel.
    """
    nodes = split_nodes(tree, max_nodes)
    total = len(split_nodes(tree))
    dist = hyperplane_distance(tree, observations)
    active = node_paths(tree, observations)
    steps = torch.arange(observations.shape[0]).numpy()
    cols = 1 if len(nodes) <= 3 else 2
    rows = max(1, math.ceil(len(nodes) / cols))
    fig = figure(5.2 * cols + 1.0, 1.9 * rows + 0.8)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True).reshape(-1)
    if spec.discrete:
        colour = {"c": actions.numpy(), "cmap": action_cmap(spec.n_actions), "vmin": -0.5,
                  "vmax": spec.n_actions - 0.5}
    else:
        low, high = action_range(spec, actions[:, 0])
        colour = {"c": actions[:, 0].numpy(), "cmap": CONTINUOUS_CMAP, "vmin": low, "vmax": high}
    points = None
    for axis, node in zip(axes, nodes, strict=False):
        on = active[:, node].numpy()
        d = dist[:, node].numpy()
        axis.axhline(0.0, color="0.5", lw=0.8, ls="--")
        axis.scatter(steps[~on], d[~on], s=3, c="0.7", linewidths=0, label="inactive")
        colour_on = dict(colour, c=colour["c"][on])
        points = axis.scatter(steps[on], d[on], s=12, linewidths=0, **colour_on)
        axis.set_title(f"node #{node}: active on {on.mean():.0%} of the steps", fontsize=9)
        axis.set_ylabel("distance")
    for axis in axes[len(nodes):]:
        axis.set_axis_off()
    for axis in axes[-cols:]:
        axis.set_xlabel("time step t")
    if spec.discrete:
        cmap = action_cmap(spec.n_actions)
        handles = [Patch(color=cmap(a), label=name) for a, name in enumerate(spec.action_names)]
        handles.append(Patch(color="0.7", label="node inactive"))
        fig.legend(handles=handles, loc="outside right center", fontsize=8, title="action (active)")
    elif points is not None:
        fig.colorbar(points, ax=list(axes), label=f"{spec.action_names[0]} (active; grey: inactive)")
    shown = f" (first {len(nodes)} of {total} split nodes)" if len(nodes) < total else ""
    fig.suptitle(title + shown, fontsize=10)
    return fig
