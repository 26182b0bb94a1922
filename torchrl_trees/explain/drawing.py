"""The tree drawn (the paper's Figure 4): rules in the splits, actions in the leaves, visits on every node.

The layout runs left to right like the if/else listing of :meth:`ObliqueTree.to_text`: one column
per level, one row per leaf, each split centred on its children; an edge's width shows the share of
the visited states that took it.
"""

from __future__ import annotations

import logging

import torch
from matplotlib import colormaps
from matplotlib.figure import Figure

from torchrl_trees.envs import EnvSpec
from torchrl_trees.explain._style import CONTINUOUS_CMAP, action_cmap, action_range, figure
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.modules.export import leaf_label, split_rule, visible_nodes

__all__ = ["plot_tree"]

logger = logging.getLogger(__name__)


def _layout(tree: ObliqueTree) -> dict[int, tuple[float, float]]:
    """``{node index: (column, row)}`` of the visible nodes: leaves on consecutive rows."""
    nodes = visible_nodes(tree)
    children: dict[int, list[int]] = {}
    for v in nodes:
        if v.parent is not None:
            children.setdefault(v.parent, []).append(v.index)
    level = {v.index: v.level for v in nodes}
    pos: dict[int, tuple[float, float]] = {}
    next_row = [0]

    def place(index: int) -> float:
        kids = children.get(index, [])
        if not kids:
            row = float(next_row[0])
            next_row[0] += 1
        else:
            row = sum(place(k) for k in kids) / len(kids)
        pos[index] = (float(level[index]), row)
        return row

    place(nodes[0].index)
    return pos


def plot_tree(tree: ObliqueTree, spec: EnvSpec, visits: torch.Tensor, title: str,
              precision: int = 3) -> Figure:
    """Draw a single tree with its rules and the visit count of every node.

    Args:
        tree: the tree.
        spec: its environment (action colours and bounds).
        visits: visits per node and leaf, ``int64 [2**d - 1 + 2**d]`` (see
            :func:`~torchrl_trees.explain.routing.visit_counts`).
        title: the figure title (say where the visits come from, and the return).
        precision: significant digits of weights, thresholds and leaf values.
    """
    nodes = visible_nodes(tree)
    pos = _layout(tree)
    n = tree.n_nodes
    total = max(int(visits[0]), 1)
    n_rows = sum(v.is_leaf for v in nodes)
    n_cols = max(v.level for v in nodes) + 1
    fig = figure(max(5.0, 2.9 * n_cols + 0.5), max(2.0, 0.52 * n_rows + 0.8))
    axis = fig.subplots()
    axis.set_axis_off()
    axis.set_xlim(-0.15, n_cols - 0.35)
    axis.set_ylim(n_rows - 0.5, -0.8)
    font = 8 if n_rows <= 8 else 6.5
    cmap = action_cmap(spec.n_actions) if spec.discrete else colormaps[CONTINUOUS_CMAP]
    low, high = (0.0, 1.0) if spec.discrete else action_range(spec, tree.leaf_value[:, 0])
    linear = tree.leaf_weight is not None and bool((tree.leaf_weight != 0).any())
    if linear:
        logger.info("plot_tree: the tree has linear leaves, whose action varies with the state: their boxes "
                    "show the rule, uncoloured (the colour scale shows a constant leaf's action)")
    for v in nodes:
        x, y = pos[v.index]
        share = int(visits[v.index]) / total
        if v.parent is not None:
            px, py = pos[v.parent]
            axis.plot([px, px + 0.45, x], [py, y, y], color="0.45", lw=0.6 + 5.0 * share, zorder=1,
                      solid_capstyle="butt")
            axis.text(x - 0.04, y - 0.08, "≤ yes" if v.branch == "left" else "> no",
                      fontsize=font - 1, color="0.35", ha="right", va="bottom")
        count = f"{int(visits[v.index])} visits ({share:.0%})"
        if v.is_leaf:
            j = v.leaf(n)
            text = f"leaf {j}: {leaf_label(tree, j, precision).removeprefix('action = ').split('  #')[0]}\n{count}"
            if spec.discrete:
                color = cmap(int(tree.leaf_value[j].argmax()))
            elif linear and bool((tree.leaf_weight[j] != 0).any()):
                color = "0.93"  # no single action to colour
            else:
                color = cmap((float(tree.leaf_value[j, 0]) - low) / (high - low))
            box = {"boxstyle": "round,pad=0.3", "fc": color, "ec": "0.3", "alpha": 0.85}
        else:
            text = f"#{v.index}: {split_rule(tree, v.index, precision)}\n{count}"
            box = {"boxstyle": "square,pad=0.3", "fc": "white", "ec": "0.2"}
        axis.text(x, y, text, fontsize=font, ha="left", va="center", bbox=box, zorder=2,
                  family="DejaVu Sans Mono")
    axis.set_title(title, fontsize=10)
    return fig
