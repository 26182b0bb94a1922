"""Beyond the paper: where tree and oracle disagree, and which features each node actually uses.

A node's weight ``w_i`` alone says little (features have different scales), so the importance of
feature ``i`` at node ``k`` is ``|w_ki| · std(x_i)`` over the visited states that pass through
node ``k``: how much feature ``i`` moves ``w·x`` there. It is normalised to sum to 1 per node.
"""

from __future__ import annotations

import torch
from matplotlib.figure import Figure

from torchrl_trees.envs import EnvSpec
from torchrl_trees.explain._style import figure
from torchrl_trees.explain.routing import node_paths
from torchrl_trees.modules import ObliqueTree

__all__ = ["disagreement", "feature_importance", "node_disagreement", "plot_importance"]


def feature_importance(tree: ObliqueTree, x: torch.Tensor) -> torch.Tensor:
    """Normalised ``|w_ki| · std(x_i | x reaches node k)``: ``[N, D] -> [2**d - 1, D]``.

    Rows of pass-through nodes and of nodes fewer than two observations reach are NaN; a row whose
    features do not vary at the node is all zeros.

    Example:
        >>> tree = ObliqueTree(torch.tensor([[1.0, 1.0]]), torch.zeros(1), torch.zeros(2, 1))
        >>> x = torch.stack([torch.arange(10.0), 3 * torch.arange(10.0)], -1)
        >>> feature_importance(tree, x)
        tensor([[0.2500, 0.7500]])
    """
    paths = node_paths(tree, x)
    x = x.to(tree.weight.dtype)
    out = torch.full((tree.n_nodes, tree.n_features), torch.nan, dtype=tree.weight.dtype)
    for k in range(tree.n_nodes):
        here = x[paths[:, k]]
        w = tree.weight[k].detach().abs()
        if not bool((w > 0).any()) or here.shape[0] < 2:
            continue
        raw = w * here.std(0)
        total = raw.sum()
        out[k] = raw / total if total > 0 else raw
    return out


def disagreement(spec: EnvSpec, tree_actions: torch.Tensor, oracle_actions: torch.Tensor,
                 tolerance: float = 0.1) -> torch.Tensor:
    """Where the tree acts differently from the oracle: bool ``[N]``.

    Discrete actions: the indices differ. Continuous: some action dimension differs by more than
    ``tolerance`` times the action range (of an unbounded dimension: the range both take there).
    """
    if spec.discrete:
        return tree_actions.reshape(-1) != oracle_actions.reshape(-1)
    span = torch.tensor(spec.action_high, dtype=torch.float64) - torch.tensor(spec.action_low, dtype=torch.float64)
    a = tree_actions.reshape(-1, span.numel()).double()
    b = oracle_actions.reshape(-1, span.numel()).double()
    if not bool(torch.isfinite(span).all()):
        both = torch.cat([a, b])
        seen = (both.amax(0) - both.amin(0)) if both.shape[0] else torch.zeros_like(span)
        span = torch.where(torch.isfinite(span), span, seen)
    return ((a - b).abs() > tolerance * span).any(-1)


def node_disagreement(tree: ObliqueTree, x: torch.Tensor, disagree: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Visits ``int64 [2**d - 1 + 2**d]`` and the disagreement rate among them (NaN where unvisited)."""
    paths = node_paths(tree, x)
    visits = paths.sum(0)
    hits = (paths & disagree.reshape(-1, 1)).sum(0)
    rate = torch.where(visits > 0, hits / visits.clamp_min(1), torch.nan)
    return visits, rate


def plot_importance(tree: ObliqueTree, spec: EnvSpec, importance: torch.Tensor, nodes: list[int],
                    title: str) -> Figure:
    """Heat map of :func:`feature_importance` for the split ``nodes`` (rows) and the features (columns)."""
    names = spec.observation_names
    data = importance[nodes].numpy()
    fig = figure(max(4.5, 2.2 + 0.9 * len(names)), 1.1 + 0.3 * len(nodes))
    axis = fig.subplots()
    image = axis.imshow(data, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    axis.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    axis.set_yticks(range(len(nodes)), [f"#{k}" for k in nodes], fontsize=8)
    if len(nodes) * len(names) <= 120:
        for r in range(len(nodes)):
            for c in range(len(names)):
                if data[r, c] == data[r, c]:  # not NaN
                    axis.text(c, r, f"{data[r, c]:.2f}", ha="center", va="center", fontsize=7,
                              color="white" if data[r, c] > 0.6 else "black")
    axis.set_ylabel("split node")
    fig.colorbar(image, ax=axis, label="share of |w_i|·std(x_i)", fraction=0.08)
    axis.set_title(title, fontsize=9)
    return fig
