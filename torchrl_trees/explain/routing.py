"""Per-node views of a tree on observations: the active path, the signed distance to each hyperplane."""

from __future__ import annotations

import torch

from torchrl_trees.modules import ObliqueTree

__all__ = ["hyperplane_distance", "node_paths", "visit_counts"]


def _single(tree: ObliqueTree, x: torch.Tensor, what: str) -> torch.Tensor:
    if len(tree.ensemble_shape):
        raise ValueError(f"{what} needs a single tree; select one ensemble member with tree[e]")
    if x.ndim != 2 or x.shape[-1] != tree.n_features:
        raise ValueError(f"{what} expects observations [N, D={tree.n_features}], got {tuple(x.shape)}")
    return x.to(tree.weight.dtype)


def node_paths(tree: ObliqueTree, x: torch.Tensor) -> torch.Tensor:
    """Which nodes each observation passes through: ``x [N, D] -> bool [N, 2**d - 1 + 2**d]``.

    Column ``k < 2**d - 1`` is split node ``k``, column ``2**d - 1 + j`` is leaf ``j``; every row has
    exactly ``d + 1`` ``True`` entries (the root, ``d - 1`` inner nodes, one leaf). Pass-through nodes
    are on the path like any other node (they send everything left).

    Example:
        >>> tree = ObliqueTree(torch.ones(3, 1), torch.tensor([0.0, -1.0, 1.0]), torch.zeros(4, 1))
        >>> node_paths(tree, torch.tensor([[0.5]])).int()
        tensor([[1, 0, 1, 0, 0, 1, 0]], dtype=torch.int32)
    """
    x = _single(tree, x, "node_paths")
    n, rows = tree.n_nodes, torch.arange(x.shape[0])
    right = (x @ tree.weight.detach().T) > tree.threshold.detach()  # [N, n]
    mask = torch.zeros(x.shape[0], n + tree.n_leaves, dtype=torch.bool)
    node = torch.zeros(x.shape[0], dtype=torch.long)
    for _ in range(tree.depth):
        mask[rows, node] = True
        node = 2 * node + 1 + right[rows, node].long()
    mask[rows, node] = True
    return mask


def visit_counts(tree: ObliqueTree, x: torch.Tensor) -> torch.Tensor:
    """How many of the observations ``x [N, D]`` pass through each node and leaf: ``int64 [2**d - 1 + 2**d]``."""
    return node_paths(tree, x).sum(0)


def hyperplane_distance(tree: ObliqueTree, x: torch.Tensor) -> torch.Tensor:
    """Signed Euclidean distance of each observation to each node's hyperplane: ``[N, D] -> [N, 2**d - 1]``.

    ``(w·x - t) / ‖w‖``: positive on the side that goes right, zero on the hyperplane, NaN for
    pass-through nodes (``w = 0``, no hyperplane).

    Example:
        >>> tree = ObliqueTree(torch.tensor([[3.0, 4.0]]), torch.tensor([5.0]), torch.zeros(2, 1))
        >>> hyperplane_distance(tree, torch.tensor([[3.0, 4.0], [1.0, 0.5], [0.0, 0.0]]))
        tensor([[ 4.],
                [ 0.],
                [-1.]])
    """
    x = _single(tree, x, "hyperplane_distance")
    w, t = tree.weight.detach(), tree.threshold.detach()
    norm = w.norm(dim=-1)
    dist = (x @ w.T - t) / norm
    return torch.where(norm > 0, dist, torch.nan)
