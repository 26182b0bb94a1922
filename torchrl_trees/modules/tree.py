"""``ObliqueTree``: a complete binary oblique decision tree (or an ensemble of them) as tensors."""

from __future__ import annotations

import functools
import math
import os
import unicodedata
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_trees.modules import _sklearn_import, export

__all__ = ["MAX_NAME_LENGTH", "ObliqueTree"]

# Hard routing, by size (measured by benchmarks/tree_inference.py, whose columns force each path):
# a few rows walk a Python list of all-node decisions; up to 16 rows of shallow trees take the
# walk-free path matrix; while rows * nodes stays small every node's projection comes from one
# batched matmul followed by d lookups ("dense"); beyond that only the first ``_DENSE_LEVELS`` levels
# are dense and the deeper ones gather one weight row per observation and level ("gather").
_DENSE_MAX_ELEMENTS = 1 << 16
_DENSE_LEVELS = 4
_DENSE_MAX_DEPTH_EXPORT = 6
# At most this many rows (all trees together): decisions as a Python list, walked in Python.
_PYTHON_WALK_MAX_ROWS = 4
# Batches of at most this many rows of trees up to this depth use the walk-free path matrix.
_PATH_MATRIX_MAX_ROWS = 16
_PATH_MATRIX_MAX_DEPTH = 8

MAX_NAME_LENGTH = 256
"""Longest feature or action name (in characters) an :class:`ObliqueTree` accepts. Names appear in
every rule of the text, DOT and Python exports, so a megabyte name in a tree file would make a
depth-12 listing gigabytes long."""

# Characters no name may hold: controls (newlines, tabs, NUL, ...), line/paragraph separators and
# lone surrogates (which no UTF-8 file can hold), and the bidirectional overrides and isolates that
# make text display in another order than it reads ("Trojan Source").
_FORBIDDEN_CATEGORIES = frozenset({"Cc", "Cs", "Zl", "Zp"})
_BIDI_CONTROLS = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def _check_names(names: Sequence[str] | None, what: str, expected: int, count: str) -> tuple[str, ...] | None:
    """``names`` as a tuple of ``expected`` strings, refused if one could forge a line of the exports."""
    if names is None:
        return None
    if isinstance(names, str | bytes):
        raise TypeError(f"{what} must be a sequence of names, not a single {type(names).__name__} ({names!r:.60})")
    names = tuple(str(n) for n in names)
    if len(names) != expected:
        raise ValueError(f"{len(names)} {what.replace('_', ' ')} for {expected} {count}")
    for i, n in enumerate(names):
        if len(n) > MAX_NAME_LENGTH:
            raise ValueError(f"{what}[{i}] is {len(n):,} characters long, more than the {MAX_NAME_LENGTH} "
                             f"a name may have ({n[:40]!r}...)")
        bad = next((c for c in n if unicodedata.category(c) in _FORBIDDEN_CATEGORIES or c in _BIDI_CONTROLS), None)
        if bad is not None:
            raise ValueError(f"{what}[{i}] = {n!r} holds the control character {bad!r} "
                             f"(U+{ord(bad):04X}); names may not hold line breaks, tabs or other "
                             "control characters, which would forge lines in the exported rules")
    return names


def _check_leaf_weight(leaf_weight, kind: str, leaf_value: torch.Tensor, n_features: int) -> None:
    """Refuse linear-leaf weights that do not fit ``leaf_value [*E, L, K]`` and ``D`` features."""
    if not isinstance(leaf_weight, torch.Tensor) or not leaf_weight.is_floating_point():
        raise TypeError(f"leaf_weight must be a floating-point torch.Tensor or None, got {type(leaf_weight).__name__}"
                        + (f" of dtype {leaf_weight.dtype}" if isinstance(leaf_weight, torch.Tensor) else ""))
    if kind != "regression":
        raise ValueError("leaf_weight (linear leaves) needs kind='regression': a classification leaf holds "
                         "class scores, not an action a linear model could compute")
    expected = (*leaf_value.shape, n_features)
    if tuple(leaf_weight.shape) != expected:
        raise ValueError(f"leaf_weight has shape {tuple(leaf_weight.shape)}, expected [*E, 2**d, K, D] = "
                         f"{expected} (leaf_value {tuple(leaf_value.shape)}, D = {n_features})")
    if leaf_weight.dtype != leaf_value.dtype:
        raise TypeError(f"leaf_weight and leaf_value must share a dtype, got {leaf_weight.dtype}, {leaf_value.dtype}")


def _check_action_bounds(low, high, kind: str, k: int) -> tuple[tuple[float, ...] | None, tuple[float, ...] | None]:
    """``action_low`` / ``action_high`` as tuples of ``K`` floats (both or neither), ``low <= high``."""
    if low is None and high is None:
        return None, None
    if low is None or high is None:
        raise ValueError("pass both action_low and action_high, or neither")
    if kind != "regression":
        raise ValueError("action_low / action_high (the clip of the output) need kind='regression'")
    out = []
    for what, bound in (("action_low", low), ("action_high", high)):
        if isinstance(bound, str | bytes):
            raise TypeError(f"{what} must be a sequence of {k} numbers, not a {type(bound).__name__}")
        values = tuple(float(v) for v in (bound.tolist() if isinstance(bound, torch.Tensor) else bound))
        if len(values) != k:
            raise ValueError(f"{what} has {len(values)} values for {k} outputs")
        if any(math.isnan(v) for v in values):
            raise ValueError(f"{what} = {values} holds NaN")
        out.append(values)
    if any(lo > hi for lo, hi in zip(*out, strict=True)):
        raise ValueError(f"action_low {out[0]} exceeds action_high {out[1]} somewhere")
    return out[0], out[1]


@functools.lru_cache(maxsize=64)
def _path_matrix(depth: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``A [2**d - 1, 2**d]``: -1 where the leaf lies in the node's left subtree, +1 right, else 0."""
    a = torch.zeros(2**depth - 1, 2**depth, dtype=dtype)
    for node in range(2**depth - 1):
        level = (node + 1).bit_length() - 1
        span = 2 ** (depth - level)
        lo = (node - (2**level - 1)) * span
        a[node, lo : lo + span // 2] = -1
        a[node, lo + span // 2 : lo + span] = 1
    return a.to(device)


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
            Names are at most :data:`MAX_NAME_LENGTH` characters and hold no control characters
            (newlines, tabs, ...); the exports escape whatever else they need to.
        leaf_weight: optional, ``kind="regression"`` only: **linear leaves**, shape
            ``[*E, 2**d, K, D]``. Leaf ``l`` then outputs ``leaf_value[l] + leaf_weight[l] @ x``
            (``leaf_value`` is the bias); a zero row is a constant leaf. Routing is unchanged.
        action_low / action_high: optional, ``kind="regression"`` only: ``K`` bounds (infinite
            allowed) to which every output is clipped, so that the tree computes the action the
            env receives (a linear leaf extrapolates past the bounds; :class:`TreePolicy` clips to
            its action spec either way). Both or neither.

    The tensors are copied into parameters with ``requires_grad=False``; call
    ``tree.requires_grad_(True)`` to train them through the soft mode (``forward(x, temperature=τ)``).

    Shapes:
        ``forward(x)``: ``x`` is ``[*E, *B, D]`` (the leading dims must equal the ensemble shape
        ``*E``; use ``x.expand(*E, *x.shape)`` to show every tree the same batch) and the output is
        ``[*E, *B, K]``. ``x`` is cast to the tree's dtype.

    Example:
        >>> w = torch.tensor([[1.0, -1.0]])            # one split: x0 - x1 > 0.5 goes right
        >>> tree = ObliqueTree(w, torch.tensor([0.5]), torch.tensor([[0.0], [1.0]]), kind="regression")
        >>> tree(torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
        tensor([[1.],
                [0.]])
        >>> tree.leaf_index(torch.tensor([[1.0, 0.0], [0.5, 0.0]]))   # 0.5 > 0.5 is false: left
        tensor([1, 0])
        >>> linear = ObliqueTree(w, torch.tensor([0.5]), torch.tensor([[0.0], [1.0]]), kind="regression",
        ...                      leaf_weight=torch.tensor([[[0.0, 2.0]], [[0.0, 0.0]]]),  # leaf 0: 2*x1
        ...                      action_low=[-1.0], action_high=[1.0])
        >>> linear(torch.tensor([[0.0, 0.25], [0.0, 3.0], [1.0, 0.0]]))          # clipped to [-1, 1]
        tensor([[0.5000],
                [1.0000],
                [1.0000]])
    """

    def __init__(
        self,
        weight: torch.Tensor,
        threshold: torch.Tensor,
        leaf_value: torch.Tensor,
        *,
        kind: str = "classification",
        feature_names: Sequence[str] | None = None,
        action_names: Sequence[str] | None = None,
        leaf_weight: torch.Tensor | None = None,
        action_low: Sequence[float] | None = None,
        action_high: Sequence[float] | None = None,
    ):
        super().__init__()
        if kind not in ("classification", "regression"):
            raise ValueError(f"kind must be 'classification' or 'regression', got {kind!r}")
        for name, t in (("weight", weight), ("threshold", threshold), ("leaf_value", leaf_value)):
            if not isinstance(t, torch.Tensor) or not t.is_floating_point():
                raise TypeError(f"{name} must be a floating-point torch.Tensor, got {type(t).__name__}"
                                + (f" of dtype {t.dtype}" if isinstance(t, torch.Tensor) else ""))
        if weight.ndim < 2 or threshold.ndim != weight.ndim - 1 or leaf_value.ndim != weight.ndim:
            raise ValueError(
                "expected weight [*E, 2**d-1, D], threshold [*E, 2**d-1], leaf_value [*E, 2**d, K]; "
                f"got {tuple(weight.shape)}, {tuple(threshold.shape)}, {tuple(leaf_value.shape)}"
            )
        n_nodes = weight.shape[-2]
        depth = round(math.log2(n_nodes + 1)) if n_nodes > 0 else 0
        if 2**depth - 1 != n_nodes or depth < 1:
            raise ValueError(f"the number of split nodes must be 2**d - 1 with d >= 1, got {n_nodes}")
        ens = weight.shape[:-2]
        if threshold.shape != (*ens, n_nodes) or leaf_value.shape[:-1] != (*ens, 2**depth):
            raise ValueError(
                f"shapes disagree: weight {tuple(weight.shape)}, threshold {tuple(threshold.shape)}, "
                f"leaf_value {tuple(leaf_value.shape)} (expected [*E, {n_nodes}], [*E, {2**depth}, K])"
            )
        if weight.shape[-1] < 1 or leaf_value.shape[-1] < 1:
            raise ValueError(f"need D >= 1 features and K >= 1 outputs, got D={weight.shape[-1]}, "
                             f"K={leaf_value.shape[-1]}")
        if not (weight.dtype == threshold.dtype == leaf_value.dtype):
            raise TypeError(f"weight, threshold and leaf_value must share a dtype, got {weight.dtype}, "
                            f"{threshold.dtype}, {leaf_value.dtype}")
        feature_names = _check_names(feature_names, "feature_names", weight.shape[-1], "features")
        action_names = _check_names(action_names, "action_names", leaf_value.shape[-1], "outputs")
        if leaf_weight is not None:
            _check_leaf_weight(leaf_weight, kind, leaf_value, weight.shape[-1])
        action_low, action_high = _check_action_bounds(action_low, action_high, kind, leaf_value.shape[-1])
        self.weight = nn.Parameter(weight.detach().clone(), requires_grad=False)
        self.threshold = nn.Parameter(threshold.detach().clone(), requires_grad=False)
        self.leaf_value = nn.Parameter(leaf_value.detach().clone(), requires_grad=False)
        if leaf_weight is None:
            self.register_parameter("leaf_weight", None)
        else:
            self.leaf_weight = nn.Parameter(leaf_weight.detach().clone(), requires_grad=False)
        self.kind = kind
        self.depth = depth
        self.feature_names = feature_names
        self.action_names = action_names
        self.action_low = action_low
        self.action_high = action_high

    # ------------------------------------------------------------------ shapes
    @property
    def ensemble_shape(self) -> torch.Size:
        """The ensemble shape ``*E`` (``torch.Size([])`` for a single tree)."""
        return self.weight.shape[:-2]

    @property
    def n_features(self) -> int:
        """Observation dimension ``D``."""
        return self.weight.shape[-1]

    @property
    def n_outputs(self) -> int:
        """Leaf width ``K`` (number of classes, or action dimension)."""
        return self.leaf_value.shape[-1]

    @property
    def n_nodes(self) -> int:
        """Number of (split or pass-through) nodes ``2**d - 1``."""
        return self.weight.shape[-2]

    @property
    def n_leaves(self) -> int:
        """Number of leaves ``2**d``."""
        return self.leaf_value.shape[-2]

    @property
    def has_linear_leaves(self) -> bool:
        """Whether the leaves are linear models (``leaf_weight`` is set)."""
        return self.leaf_weight is not None

    def _meta(self) -> dict:
        return {"kind": self.kind, "feature_names": self.feature_names, "action_names": self.action_names,
                "action_low": self.action_low, "action_high": self.action_high}

    def _like(self, weight, threshold, leaf_value, leaf_weight=None) -> ObliqueTree:
        """A tree of these tensors with this tree's kind, names and bounds."""
        return ObliqueTree(weight, threshold, leaf_value, leaf_weight=leaf_weight, **self._meta())

    def _clip(self, value: torch.Tensor) -> torch.Tensor:
        """``value [..., K]`` clipped to ``action_low``/``action_high`` (as it is without bounds)."""
        if self.action_low is None:
            return value
        low = torch.tensor(self.action_low, dtype=value.dtype, device=value.device)
        high = torch.tensor(self.action_high, dtype=value.dtype, device=value.device)
        return torch.clamp(value, low, high)

    def _flatten_input(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
        """``[*E, *B, D] -> ([e, b, D], *B)`` after checking the shape."""
        ens = self.ensemble_shape
        if x.ndim < len(ens) + 1 or x.shape[-1] != self.n_features or x.shape[: len(ens)] != ens:
            raise ValueError(
                f"expected observations of shape [*E={tuple(ens)}, *B, D={self.n_features}], "
                f"got {tuple(x.shape)}"
                + (" (an ensemble tree needs the ensemble dims first; x.expand(*E, *x.shape) "
                   "shows every tree the same batch)" if len(ens) else "")
            )
        batch = x.shape[len(ens) : -1]
        xf = x.to(self.weight.dtype).reshape(math.prod(ens), -1, self.n_features)
        return xf, batch

    # ------------------------------------------------------------------ hard routing
    def _route(self, xf: torch.Tensor) -> torch.Tensor:
        """Leaf index ``[e, b]`` of flattened observations ``[e, b, D]``."""
        n_ens, n_rows, dim = xf.shape
        n_nodes, depth = self.n_nodes, self.depth
        w = self.weight.reshape(n_ens, n_nodes, dim)
        t = self.threshold.reshape(n_ens, n_nodes)
        if torch.compiler.is_compiling() or torch.jit.is_tracing():
            # torch.export / compile / trace: choose by depth only, so that a dynamic batch
            # dimension needs no shape guard.
            dense_levels = depth if depth <= _DENSE_MAX_DEPTH_EXPORT else _DENSE_LEVELS
        elif n_ens * n_rows <= _PYTHON_WALK_MAX_ROWS:
            # A handful of observations (a single env's step): all decisions by one matmul, then
            # d steps of a plain Python walk, far cheaper than d rounds of tensor ops.
            decision = (torch.bmm(xf, w.transpose(1, 2)) > t.unsqueeze(1)).reshape(-1, n_nodes)
            leaves = []
            for row in decision.tolist():
                node = 0
                while node < n_nodes:
                    node = 2 * node + 1 + row[node]
                leaves.append(node - n_nodes)
            return torch.tensor(leaves, dtype=torch.long, device=xf.device).reshape(n_ens, n_rows)
        elif n_ens * n_rows <= _PATH_MATRIX_MAX_ROWS and depth <= _PATH_MATRIX_MAX_DEPTH:
            # Tiny batches: no walk at all. With s = ±1 the decisions (right/left) of all nodes,
            # s @ A (A[node, leaf] = ±1 if the leaf is in the node's right/left subtree) scores d
            # for the leaf every decision agrees with and at most d - 2 for any other leaf.
            proj = torch.bmm(xf, w.transpose(1, 2))
            signs = torch.where(proj > t.unsqueeze(1), 1.0, -1.0).to(xf.dtype)
            return torch.matmul(signs, _path_matrix(depth, xf.dtype, xf.device)).argmax(-1)
        elif n_ens * n_rows * n_nodes <= _DENSE_MAX_ELEMENTS:
            dense_levels = depth
        else:
            dense_levels = min(depth, _DENSE_LEVELS)
        n_dense = 2**dense_levels - 1
        # All nodes of the first levels at once: [e, b, n_dense] decisions, then d lookups.
        proj = torch.bmm(xf, w[:, :n_dense].transpose(1, 2))
        decision = (proj > t[:, None, :n_dense]).reshape(-1)
        base = torch.arange(n_ens * n_rows, device=xf.device).reshape(n_ens, n_rows) * n_dense
        node = torch.zeros(n_ens, n_rows, dtype=torch.long, device=xf.device)
        for _ in range(dense_levels):
            node = 2 * node + 1 + decision[base + node].long()
        if dense_levels == depth:
            return node - n_nodes
        # Deeper levels: gather each observation's node row [w, -t] and test [w, -t]·[x, 1] > 0
        # (for a one-hot w this is x_f - t > 0, exactly x_f > t in floating point).
        w_aug = torch.cat([w, -t.unsqueeze(-1)], dim=-1).reshape(n_ens * n_nodes, dim + 1)
        x_aug = torch.cat([xf, xf.new_ones(n_ens, n_rows, 1)], dim=-1).reshape(n_ens * n_rows, dim + 1)
        node = node.reshape(-1)
        offset = None
        if n_ens > 1:
            offset = (torch.arange(n_ens, device=xf.device) * n_nodes).repeat_interleave(n_rows)
        for _ in range(depth - dense_levels):
            index = node if offset is None else node + offset
            right = w_aug.index_select(0, index).mul_(x_aug).sum(-1) > 0
            node = node * 2 + 1 + right
        return (node - n_nodes).reshape(n_ens, n_rows)

    def leaf_index(self, x: torch.Tensor) -> torch.Tensor:
        """Index (``0 .. 2**d - 1``) of the leaf each observation reaches: ``[*E, *B, D] -> [*E, *B]``.

        Example:
            >>> tree = ObliqueTree(torch.ones(3, 1), torch.tensor([0.0, -1.0, 1.0]), torch.zeros(4, 1))
            >>> tree.leaf_index(torch.tensor([[-2.0], [-0.5], [0.5], [2.0]]))
            tensor([0, 1, 2, 3])
        """
        xf, batch = self._flatten_input(x)
        return self._route(xf).reshape((*self.ensemble_shape, *batch))

    def _at_leaves(self, x: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """``values [*E, L, *V]`` at the leaf each observation ``[*E, *B, D]`` reaches -> ``[*E, *B, *V]``."""
        xf, batch = self._flatten_input(x)
        leaf = self._route(xf)
        ens, tail = self.ensemble_shape, values.shape[len(self.ensemble_shape) + 1 :]
        offset = (torch.arange(leaf.shape[0], device=leaf.device) * self.n_leaves).unsqueeze(-1)
        return values.reshape(-1, *tail)[leaf + offset].reshape((*ens, *batch, *tail))

    def forward(self, x: torch.Tensor, temperature: float | None = None) -> torch.Tensor:
        """Leaf values: ``[*E, *B, D] -> [*E, *B, K]`` (linear leaves: ``leaf_value[l] + leaf_weight[l] @ x``
        at the reached leaf ``l``), clipped to ``action_low``/``action_high`` where the tree has them.

        Args:
            x: observations ``[*E, *B, D]``.
            temperature: ``None`` (default) for hard routing; a positive float for the soft mode
                (see :meth:`soft_forward`).
        """
        if temperature is not None:
            return self.soft_forward(x, temperature)
        if self.leaf_weight is None:
            return self._clip(self._at_leaves(x, self.leaf_value))
        xf, batch = self._flatten_input(x)
        n_ens, _, dim = xf.shape
        leaf = self._route(xf)
        offset = (torch.arange(n_ens, device=leaf.device) * self.n_leaves).unsqueeze(-1)
        flat = (leaf + offset).reshape(-1)  # [e*b] rows of the flattened leaves
        k = self.n_outputs
        bias = self.leaf_value.reshape(-1, k).index_select(0, flat)
        slope = self.leaf_weight.reshape(-1, k, dim).index_select(0, flat)  # [e*b, K, D]
        out = torch.baddbmm(bias.unsqueeze(-1), slope, xf.reshape(-1, dim, 1)).squeeze(-1)
        return self._clip(out).reshape((*self.ensemble_shape, *batch, k))

    def predict_action(self, x: torch.Tensor) -> torch.Tensor:
        """The action: argmax index ``[*E, *B]`` (int64) for classification, the output
        ``[*E, *B, K]`` (:meth:`forward`) for regression.

        Example:
            >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
            >>> tree.predict_action(torch.tensor([[-1.0], [1.0]]))
            tensor([0, 1])
        """
        if self.kind == "regression":
            return self(x)
        return self._at_leaves(x, self.leaf_value.argmax(-1))

    # ------------------------------------------------------------------ soft routing
    def soft_forward(self, x: torch.Tensor, temperature: float) -> torch.Tensor:
        """Differentiable soft routing: ``[*E, *B, D] -> [*E, *B, K]``.

        Each node sends ``x`` right with probability ``sigmoid((w·x - t) / temperature)``; a leaf's
        weight is the product of the probabilities along its path, and the output mixes the leaf
        values (linear leaves: each leaf's clipped output at ``x``) by these weights. Gradients
        reach ``weight``, ``threshold``, ``leaf_value`` and ``leaf_weight`` (once they require grad). As ``temperature -> 0`` the output tends to the hard one for every ``x``
        not on a hyperplane (where the soft mode splits 50/50 while the hard mode goes left).

        Example:
            >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[0.0], [1.0]]),
            ...                    kind="regression")
            >>> tree(torch.tensor([[0.0], [100.0]]), temperature=1.0)
            tensor([[0.5000],
                    [1.0000]])
        """
        if not isinstance(temperature, int | float) or not temperature > 0:
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        xf, batch = self._flatten_input(x)
        n_ens, n_rows, dim = xf.shape
        w = self.weight.reshape(n_ens, self.n_nodes, dim)
        t = self.threshold.reshape(n_ens, 1, self.n_nodes)
        z = (torch.bmm(xf, w.transpose(1, 2)) - t) / temperature  # [e, b, n]
        right, left = torch.sigmoid(z), torch.sigmoid(-z)
        prob = xf.new_ones(n_ens, n_rows, 1)
        for level in range(self.depth):
            lo, hi = 2**level - 1, 2 ** (level + 1) - 1
            prob = torch.stack((prob * left[..., lo:hi], prob * right[..., lo:hi]), dim=-1)
            prob = prob.reshape(n_ens, n_rows, 2 ** (level + 1))
        values = self.leaf_value.reshape(n_ens, self.n_leaves, self.n_outputs)
        if self.leaf_weight is None:
            out = torch.bmm(prob, self._clip(values))
        else:  # every leaf's output at every x: [e, b, L, K]
            slope = self.leaf_weight.reshape(n_ens, self.n_leaves, self.n_outputs, dim)
            per_leaf = self._clip(torch.einsum("ebd,elkd->eblk", xf, slope) + values.unsqueeze(1))
            out = (prob.unsqueeze(-1) * per_leaf).sum(-2)
        return out.reshape((*self.ensemble_shape, *batch, self.n_outputs))

    # ------------------------------------------------------------------ ensembles
    def __getitem__(self, index) -> ObliqueTree:
        """Select ensemble members: ``tree[e]`` (one tree), ``tree[2:5]`` (a sub-ensemble), ``tree[i, j]``.

        Indices apply to the ensemble dims only (ints, slices, or 1-D index tensors/lists).

        Example:
            >>> ens = ObliqueTree(torch.randn(4, 3, 2), torch.randn(4, 3), torch.randn(4, 4, 1))
            >>> ens[1].ensemble_shape, ens[1:3].ensemble_shape
            (torch.Size([]), torch.Size([2]))
        """
        ens = self.ensemble_shape
        index = index if isinstance(index, tuple) else (index,)
        if len(ens) == 0:
            raise IndexError("this is a single tree (no ensemble dimension); there is nothing to select")
        if len(index) > len(ens):
            raise IndexError(f"{len(index)} indices for an ensemble of shape {tuple(ens)}")
        for i in index:
            if i is Ellipsis or i is None:
                raise IndexError("Ellipsis/None indices are not supported; index the ensemble dims only")
        return self._like(self.weight[index], self.threshold[index], self.leaf_value[index],
                          None if self.leaf_weight is None else self.leaf_weight[index])

    def select(self, index) -> ObliqueTree:
        """Same as ``tree[index]``: one member (or a sub-ensemble) of an ensemble."""
        return self[index]

    def __bool__(self) -> bool:
        # defined so that truth tests never fall back to __len__ (which a single tree lacks)
        return True

    def __len__(self) -> int:
        if len(self.ensemble_shape) == 0:
            raise TypeError("a single ObliqueTree has no len(); it has no ensemble dimension")
        return self.ensemble_shape[0]

    @staticmethod
    def stack(trees: Sequence[ObliqueTree]) -> ObliqueTree:
        """Stack trees of equal depth, ``D``, ``K``, kind, names and ensemble shape into an ensemble.

        The result has ensemble shape ``(len(trees), *E)``. Trees of different depth can be made
        equal with :meth:`with_depth` first.

        Example:
            >>> a = ObliqueTree(torch.randn(3, 2), torch.randn(3), torch.randn(4, 1), kind="regression")
            >>> b = ObliqueTree(torch.randn(1, 2), torch.randn(1), torch.randn(2, 1), kind="regression")
            >>> ObliqueTree.stack([a, b.with_depth(2)]).ensemble_shape
            torch.Size([2])
        """
        trees = list(trees)
        if not trees:
            raise ValueError("stack needs at least one tree")
        first = trees[0]
        for i, tr in enumerate(trees):
            if not isinstance(tr, ObliqueTree):
                raise TypeError(f"trees[{i}] is a {type(tr).__name__}, not an ObliqueTree")
            if tr.weight.shape != first.weight.shape or tr.leaf_value.shape != first.leaf_value.shape:
                hint = " (use tree.with_depth(d) to bring trees to a common depth)" if tr.depth != first.depth else ""
                raise ValueError(
                    f"trees[{i}] has weight {tuple(tr.weight.shape)}, leaf_value {tuple(tr.leaf_value.shape)} "
                    f"but trees[0] has {tuple(first.weight.shape)}, {tuple(first.leaf_value.shape)}{hint}"
                )
            if tr._meta() != first._meta():
                raise ValueError(f"trees[{i}] differs from trees[0] in kind or feature/action names (or action "
                                 f"bounds): {tr._meta()} vs {first._meta()}")
            if tr.has_linear_leaves != first.has_linear_leaves:
                raise ValueError(f"trees[{i}] has {'linear' if tr.has_linear_leaves else 'constant'} leaves, "
                                 f"trees[0] {'linear' if first.has_linear_leaves else 'constant'} ones; "
                                 "an ensemble's members share one leaf kind")
            if tr.weight.dtype != first.weight.dtype or tr.weight.device != first.weight.device:
                raise ValueError(f"trees[{i}] has dtype/device {tr.weight.dtype}/{tr.weight.device}, "
                                 f"trees[0] {first.weight.dtype}/{first.weight.device}")
        return first._like(
            torch.stack([tr.weight for tr in trees]),
            torch.stack([tr.threshold for tr in trees]),
            torch.stack([tr.leaf_value for tr in trees]),
            None if first.leaf_weight is None else torch.stack([tr.leaf_weight for tr in trees]),
        )

    def with_depth(self, depth: int) -> ObliqueTree:
        """The same function as a complete tree of a larger (or equal) ``depth``.

        The old leaves become pass-through nodes whose subtrees' leaves all carry the old value
        (and linear model).

        Example:
            >>> tree = ObliqueTree(torch.ones(1, 1), torch.zeros(1), torch.tensor([[0.0], [1.0]]))
            >>> deeper, x = tree.with_depth(3), torch.randn(5, 1)
            >>> deeper.depth, bool((deeper(x) == tree(x)).all())
            (3, True)
        """
        if not isinstance(depth, int) or depth < self.depth:
            raise ValueError(f"depth must be an int >= the current depth {self.depth}, got {depth!r}")
        ens, dim = self.ensemble_shape, self.n_features
        extra = 2**depth - 1 - self.n_nodes
        weight = torch.cat([self.weight, self.weight.new_zeros(*ens, extra, dim)], dim=-2)
        threshold = torch.cat([self.threshold, self.threshold.new_zeros(*ens, extra)], dim=-1)
        old_leaf = torch.arange(2**depth, device=self.weight.device) >> (depth - self.depth)
        leaf_value = self.leaf_value.index_select(-2, old_leaf)
        leaf_weight = None if self.leaf_weight is None else self.leaf_weight.index_select(-3, old_leaf)
        return self._like(weight, threshold, leaf_value, leaf_weight)

    # ------------------------------------------------------------------ reading
    def _reachable(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(real_split [*E, n], reachable_node [*E, n], reachable_leaf [*E, L])`` as bools.

        A node is a real split iff it is reachable and has a non-zero weight; a constant node
        (``w = 0``) sends everything to one child (right iff ``0 > t``), so only that child is
        reachable.
        """
        n = self.n_nodes
        ens = self.ensemble_shape
        reach = torch.zeros(*ens, n + self.n_leaves, dtype=torch.bool, device=self.weight.device)
        real = (self.weight != 0).any(-1)
        reach[..., 0] = True
        goes_right = 0 > self.threshold
        for level in range(self.depth):  # children of nodes lo..hi-1 are 2lo+1, 2lo+2, ..., 2hi
            lo, hi = 2**level - 1, 2 ** (level + 1) - 1
            r, split, right = reach[..., lo:hi], real[..., lo:hi], goes_right[..., lo:hi]
            reach[..., 2 * lo + 1 : 2 * hi + 1 : 2] = r & (split | ~right)
            reach[..., 2 * lo + 2 : 2 * hi + 1 : 2] = r & (split | right)
        return real & reach[..., :n], reach[..., :n], reach[..., n:]

    def n_parameters(self) -> int | torch.Tensor:
        """Number of trainable tree parameters, counting only real split nodes and reachable leaves.

        Each real split has ``D + 1`` parameters (weights and threshold); each leaf has one (the
        action, for classification) or ``K`` (the action vector, for regression), and a linear leaf
        also its non-zero ``leaf_weight`` entries. For a complete tree of depth ``d`` with only real
        splits this is the paper's Table 4 formula ``(2**d - 1) * (D + 1) + 2**d`` (times ``K`` on
        the leaves for a ``K``-dim regression).

        Returns:
            an ``int`` for a single tree, an int64 tensor of shape ``[*E]`` for an ensemble.

        Example:
            >>> tree = ObliqueTree(torch.randn(3, 8), torch.randn(3), torch.randn(4, 4))   # LunarLander, d=2
            >>> tree.n_parameters()
            31
        """
        real, _, leaves = self._reachable()
        per_leaf = 1 if self.kind == "classification" else self.n_outputs
        count = real.sum(-1) * (self.n_features + 1) + leaves.sum(-1) * per_leaf
        if self.leaf_weight is not None:
            count = count + ((self.leaf_weight != 0).sum((-1, -2)) * leaves).sum(-1)
        return int(count) if count.ndim == 0 else count

    def to_text(self, precision: int = 4) -> str:
        """Indented if/else rules of a single tree, with feature names and rounded weights.

        Each split reads ``if w·x <= t:`` (left branch) ``else:`` (right branch), scaled so that the
        largest ``|w_i|`` is 1 (a one-feature split reads ``x_i <= t`` or ``x_i >= t``); weights and
        thresholds are shown with ``precision`` significant digits, zero weights are omitted and
        pass-through nodes do not appear. Leaves read ``action = a (name)`` (classification) or ``action = [v, ...]``;
        a linear leaf reads one line per action dimension, ``force = clip(0.31*x - 1.2*theta_dot + 0.05, -3, 3)``
        with only its non-zero terms (``clip`` only with ``action_low``/``action_high``).

        Example:
            >>> import torch
            >>> tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]),
            ...                    torch.tensor([[1.0, 0.0], [0.0, 1.0]]),
            ...                    feature_names=["position", "velocity"], action_names=["left", "right"])
            >>> print(tree.to_text())
            if 0.25*position - velocity <= 0.05:
                action = 0 (left)
            else:
                action = 1 (right)
        """
        return export.to_text(self, precision)

    def to_dot(self, precision: int = 4, name: str = "tree") -> str:
        """Graphviz DOT text of the tree (see :func:`torchrl_trees.modules.export.to_dot`)."""
        return export.to_dot(self, precision, name)

    def to_python(self, name: str = "policy") -> str:
        """Source code of a dependency-free function ``name(x) -> action`` computing the tree's action.

        ``x`` is any sequence of ``D`` numbers. The function returns the action index (an ``int``) of a
        classification tree, or the list of ``K`` floats of a regression tree. Weights and thresholds
        are written exactly (``repr`` of the float32 values); the arithmetic is Python's float64, so an
        observation within float32 rounding of a hyperplane may go the other way than in the float32
        tensor forward pass (axis-parallel splits, whose weights are 1, always agree), and a linear
        leaf's ``b + w·x`` agrees with the forward pass to float32 rounding (constant and clipped
        outputs exactly). Clipping to ``action_low``/``action_high`` is written as conditional
        expressions: the code needs no builtins. A NaN observation goes left at every split in both;
        at a linear leaf it makes the outputs with a non-zero weight on it NaN in both, and in the
        forward pass the other outputs too (``0 * NaN``), which the code writes without the term.

        Example:
            >>> import torch
            >>> tree = ObliqueTree(torch.tensor([[0.5, -2.0]]), torch.tensor([0.1]), torch.eye(2))
            >>> namespace = {}
            >>> exec(tree.to_python("act"), namespace)
            >>> namespace["act"]([1.0, 0.0]), namespace["act"]([0.0, 1.0])
            (1, 0)
        """
        return export.to_python(self, name)

    # ------------------------------------------------------------------ construction & persistence
    @classmethod
    def from_sklearn(cls, estimator, *, depth: int | None = None, n_classes: int | None = None,
                     feature_names: Sequence[str] | None = None,
                     action_names: Sequence[str] | None = None) -> ObliqueTree:
        """Convert a fitted ``DecisionTreeClassifier`` or ``DecisionTreeRegressor`` to an ``ObliqueTree``.

        Axis-parallel splits become one-hot weights. scikit-learn sends ``x[f] <= t`` left (comparing
        the float32 input with a float64 threshold); the tree sends ``w·x > t`` right, so each threshold
        is rounded *down* to float32, which gives the same decision for every float32 input. Leaves above
        the full depth become pass-through nodes (``w = 0, t = 0``) whose subtree leaves repeat the
        value, so trees sklearn stopped early convert too. The result is float32. (NaN inputs always go
        left in an ``ObliqueTree``; sklearn's own missing-value routing is not reproduced.)

        Args:
            estimator: a fitted single-output classifier or (multi-output) regressor tree.
            depth: depth of the result (default: the sklearn tree's depth, at least 1).
            n_classes: classification only, width ``K`` of the leaf scores. With non-negative integer
                ``classes_`` (actions), class ``c`` goes to column ``c`` so that the argmax *is* the
                action even if some actions never occurred in the training data; the default is
                ``max(classes_) + 1``. Other class labels map to columns ``0 .. len(classes_) - 1``
                (and become the default ``action_names``).
            feature_names: names of the ``D`` features (default: the estimator's ``feature_names_in_``).
            action_names: names of the ``K`` outputs.

        Returns:
            An ``ObliqueTree`` with ``kind="classification"`` (leaf values are class probabilities) or
            ``kind="regression"`` (leaf values are the predicted vector, ``K = n_outputs``).

        Example:
            >>> import numpy as np
            >>> from sklearn.tree import DecisionTreeClassifier
            >>> X = np.random.default_rng(0).normal(size=(200, 3)).astype(np.float32)
            >>> clf = DecisionTreeClassifier(max_depth=3).fit(X, (X[:, 0] > 0).astype(int))
            >>> tree = ObliqueTree.from_sklearn(clf)
            >>> bool((tree.predict_action(torch.from_numpy(X)).numpy() == clf.predict(X)).all())
            True
        """
        return cls(**_sklearn_import.read_sklearn_tree(estimator, depth=depth, n_classes=n_classes,
                                                       feature_names=feature_names, action_names=action_names))

    def save(self, path: str | os.PathLike) -> None:
        """Write the tree to ``path`` (a ``torch.save`` file holding only tensors, strings and numbers).

        The file is written to a temporary name in the same folder and renamed into place, so a killed
        process never leaves a half-written tree. A constant-leaf tree without bounds is written in
        format version 1, which every release reads; ``leaf_weight`` or ``action_low``/``action_high``
        make it version 2 (:data:`~torchrl_trees.modules.export.VERSION`), which older releases refuse
        rather than misread.

        Example:
            >>> import tempfile, os
            >>> tree = ObliqueTree(torch.randn(3, 2), torch.randn(3), torch.randn(4, 2))
            >>> path = os.path.join(tempfile.mkdtemp(), "tree.pt")
            >>> tree.save(path)
            >>> bool((ObliqueTree.load(path).weight == tree.weight).all())
            True
        """
        export.save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str | torch.device = "cpu", *,
             max_depth: int | None = None) -> ObliqueTree:
        """Read a tree written by :meth:`save`.

        Loading uses ``torch.load(..., weights_only=True)``: no arbitrary object is ever unpickled.
        A file is treated as untrusted: it is refused, before anything large is allocated, if it is
        over 64 MiB, holds broadcast (stride-0) tensors, declares or holds a tree deeper than
        ``max_depth``, holds more than 2**24 tensor elements or 2**16 ensemble members, holds NaN
        or infinite values, or holds names the constructor refuses (the ``MAX_*`` limits of
        :mod:`torchrl_trees.modules.export`).

        Args:
            path: the file.
            map_location: where the tensors go (as in ``torch.load``).
            max_depth: the deepest tree accepted, default
                :data:`~torchrl_trees.modules.export.MAX_LOAD_DEPTH` (12, the deepest tree
                distillation fits); raise it only for a file you trust.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            ValueError: the file is corrupt, not an ObliqueTree file (or of a newer format version),
                or beyond one of the limits above (the message names the file, field and limit).
        """
        arguments = export.read_tree_file(path, map_location, max_depth)
        depth = arguments.pop("depth")
        try:
            tree = cls(**arguments)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: inconsistent ObliqueTree file: {err}") from err
        if tree.depth != depth:
            raise ValueError(f"{path}: stored depth {depth} disagrees with the tensors' depth {tree.depth}")
        return tree

    def extra_repr(self) -> str:
        ens = f", ensemble={tuple(self.ensemble_shape)}" if self.ensemble_shape else ""
        linear = ""
        if self.leaf_weight is not None:
            most = int((self.leaf_weight != 0).sum(-1).max()) if self.leaf_weight.numel() else 0
            linear = f", leaves=linear (at most {most} non-zero weights per output)"
        clip = f", clip=[{list(self.action_low)}, {list(self.action_high)}]" if self.action_low is not None else ""
        return (f"depth={self.depth}, features={self.n_features}, outputs={self.n_outputs}, "
                f"kind={self.kind}{ens}{linear}{clip}")
