"""``ObliqueTree``: a complete binary oblique decision tree (or an ensemble of them) as tensors."""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["ObliqueTree"]


class ObliqueTree(nn.Module):
    """Complete binary oblique decision tree of depth ``d``, optionally an ensemble of ``*E`` trees.

    Nodes are stored breadth-first (root 0; the children of node ``i`` are ``2i+1`` (left) and
    ``2i+2`` (right)). An observation ``x`` goes **right iff** ``w·x > t``. A node that does not split
    is a pass-through node (``w = 0``, ``t = 0``: always left) whose subtree's leaves carry the same
    value.

    Args:
        weight: split weights, shape ``[*E, 2**d - 1, D]``.
        threshold: split thresholds, shape ``[*E, 2**d - 1]``.
        leaf_value: leaf values, shape ``[*E, 2**d, K]``: class scores (the action is their argmax)
            for ``kind="classification"``, the action itself for ``kind="regression"``.
        kind: ``"classification"`` or ``"regression"``.
        feature_names: optional names of the ``D`` observation features.
        action_names: optional names of the ``K`` outputs (classes or action dimensions).

    Shapes:
        ``forward(x)``: ``x`` is ``[*E, *B, D]`` (the leading dims must equal the ensemble shape
        ``*E``; use ``x.expand(*E, *x.shape)`` to show every tree the same batch) and the output is
        ``[*E, *B, K]``.

    Example:
        >>> w = torch.tensor([[1.0, -1.0]])            # one split: x0 - x1 > 0.5 goes right
        >>> tree = ObliqueTree(w, torch.tensor([0.5]), torch.tensor([[0.0], [1.0]]), kind="regression")
        >>> tree(torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
        tensor([[1.],
                [0.]])
    """

    def __init__(
        self,
        weight: torch.Tensor,
        threshold: torch.Tensor,
        leaf_value: torch.Tensor,
        *,
        kind: str = "classification",
        feature_names: list[str] | tuple[str, ...] | None = None,
        action_names: list[str] | tuple[str, ...] | None = None,
    ):
        super().__init__()
        if kind not in ("classification", "regression"):
            raise ValueError(f"kind must be 'classification' or 'regression', got {kind!r}")
        if weight.ndim < 2 or threshold.ndim != weight.ndim - 1 or leaf_value.ndim != weight.ndim:
            raise ValueError(
                "expected weight [*E, 2**d-1, D], threshold [*E, 2**d-1], leaf_value [*E, 2**d, K]; "
                f"got {tuple(weight.shape)}, {tuple(threshold.shape)}, {tuple(leaf_value.shape)}"
            )
        n_nodes = weight.shape[-2]
        depth = round(math.log2(n_nodes + 1))
        if 2**depth - 1 != n_nodes or depth < 1:
            raise ValueError(f"the number of split nodes must be 2**d - 1 with d >= 1, got {n_nodes}")
        ens = weight.shape[:-2]
        if threshold.shape != (*ens, n_nodes) or leaf_value.shape[:-1] != (*ens, 2**depth):
            raise ValueError(
                f"shapes disagree: weight {tuple(weight.shape)}, threshold {tuple(threshold.shape)}, "
                f"leaf_value {tuple(leaf_value.shape)} (expected [*E, {n_nodes}], [*E, {2**depth}, K])"
            )
        if feature_names is not None and len(feature_names) != weight.shape[-1]:
            raise ValueError(f"{len(feature_names)} feature names for {weight.shape[-1]} features")
        if action_names is not None and len(action_names) != leaf_value.shape[-1]:
            raise ValueError(f"{len(action_names)} action names for {leaf_value.shape[-1]} outputs")
        self.weight = nn.Parameter(weight.detach().clone(), requires_grad=False)
        self.threshold = nn.Parameter(threshold.detach().clone(), requires_grad=False)
        self.leaf_value = nn.Parameter(leaf_value.detach().clone(), requires_grad=False)
        self.kind = kind
        self.depth = depth
        self.feature_names = tuple(feature_names) if feature_names is not None else None
        self.action_names = tuple(action_names) if action_names is not None else None

    # ------------------------------------------------------------------ shapes
    @property
    def ensemble_shape(self) -> torch.Size:
        """The ensemble shape ``*E`` (``torch.Size([])`` for a single tree)."""
        return self.weight.shape[:-2]

    @property
    def n_features(self) -> int:
        return self.weight.shape[-1]

    @property
    def n_outputs(self) -> int:
        return self.leaf_value.shape[-1]

    def _check_input(self, x: torch.Tensor) -> None:
        ens = self.ensemble_shape
        if x.shape[-1] != self.n_features or tuple(x.shape[: len(ens)]) != tuple(ens):
            raise ValueError(
                f"expected observations of shape [*E={tuple(ens)}, *B, D={self.n_features}], "
                f"got {tuple(x.shape)}"
            )

    # ------------------------------------------------------------------ routing
    def leaf_index(self, x: torch.Tensor) -> torch.Tensor:
        """Index (``0 .. 2**d - 1``) of the leaf each observation reaches: ``[*E, *B, D] -> [*E, *B]``."""
        self._check_input(x)
        ens = self.ensemble_shape
        n_ens = math.prod(ens)
        n_nodes = self.weight.shape[-2]
        batch = x.shape[len(ens) : -1]
        xf = x.reshape(n_ens, -1, self.n_features)  # [e, b, D]
        w = self.weight.reshape(n_ens * n_nodes, self.n_features)
        t = self.threshold.reshape(n_ens * n_nodes)
        offset = (torch.arange(n_ens, device=x.device) * n_nodes).unsqueeze(-1)  # [e, 1]
        node = torch.zeros(xf.shape[:2], dtype=torch.long, device=x.device)
        for _ in range(self.depth):
            flat = node + offset
            proj = (xf * w[flat]).sum(-1)
            node = 2 * node + 1 + (proj > t[flat]).long()
        return (node - n_nodes).reshape(*ens, *batch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Leaf values by hard routing: ``[*E, *B, D] -> [*E, *B, K]``."""
        leaf = self.leaf_index(x)
        ens = self.ensemble_shape
        n_ens = math.prod(ens)
        n_leaves = self.leaf_value.shape[-2]
        values = self.leaf_value.reshape(n_ens * n_leaves, self.n_outputs)
        offset = torch.arange(n_ens, device=x.device).reshape(*ens, *([1] * (leaf.ndim - len(ens))))
        return values[leaf + offset * n_leaves]

    def extra_repr(self) -> str:
        ens = f", ensemble={tuple(self.ensemble_shape)}" if self.ensemble_shape else ""
        return f"depth={self.depth}, features={self.n_features}, outputs={self.n_outputs}, kind={self.kind}{ens}"
