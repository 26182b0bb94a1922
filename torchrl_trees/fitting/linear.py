"""Linear leaves: each leaf of an oblique tree a sparse linear controller ``a = clip(W x + b, low, high)``.

The splits are OPCT's (:func:`~torchrl_trees.fitting.fit_opct`, regression on the oracle's actions);
then every leaf gets, per action dimension, a least-squares fit on the rows the splits route to it,
with at most ``leaf_nonzeros`` non-zero weights. The anchors that control MuJoCo with shallow trees
(ICCT, DSP) use such leaves.

All leaves of all ``T`` trees are fitted together from their sufficient statistics: one pass over
the rows adds, per leaf, the sums of ``[1, z, y]``'s pairwise products (``z`` the observations
standardised over all rows, float64), so the cost is ``O(T N (D + K)^2)`` for the rows plus a few
batched ``k x k`` solves per leaf and action, whatever the depth. The support is chosen greedily:

- ``"forward"`` (default): forward stepwise selection (orthogonal least squares), each step adding
  the feature whose refit lowers the leaf's (ridge-penalised) squared error the most;
- ``"largest"``: the ``k`` largest standardised coefficients of the fit on all ``D`` features, refit.

``benchmarks/linear_leaves.py`` compares them (and constant leaves) on held-out rows.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Sequence

import torch

from torchrl_trees.fitting._inputs import as_observations, as_targets
from torchrl_trees.fitting.opct import fit_opct
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.native.threads import torch_threads

__all__ = ["LINEAR_DEFAULTS", "SELECTIONS", "fit_linear", "fit_linear_leaves"]

#: the leaf model's options (:func:`fit_linear_leaves`) and their defaults
LINEAR_DEFAULTS: dict[str, object] = {
    "leaf_nonzeros": 3,  # non-zero weights per leaf and action dimension, at most
    "ridge": 1.0,  # lambda of the ridge penalty lambda |beta|^2 on the standardised coefficients
    "selection": "forward",  # how the support is chosen: "forward" or "largest"
    "min_leaf_rows": None,  # fewer rows: a constant leaf (None: 5 * (leaf_nonzeros + 1))
}

SELECTIONS = ("forward", "largest")

#: a candidate feature whose part not explained by the chosen ones has less than this share of its
#: (ridge-augmented) variance is collinear with them and never chosen
_COLLINEAR = 1e-9
#: a step whose gain is below this share of the leaf's target variance adds nothing and stops
_NO_GAIN = 1e-12
#: a tree whose rows average at least this many per non-empty leaf sums each leaf with one matmul
#: (~50 us each), else all leaves at once by sparse products (~2 us a row)
_ROWS_PER_MATMUL = 32
#: (leaf, action) problems solved at once
_CHUNK_GROUPS = 4096


def _check_options(leaf_nonzeros, ridge, selection, min_leaf_rows) -> tuple[int, float, str, int]:
    if isinstance(leaf_nonzeros, bool) or not isinstance(leaf_nonzeros, numbers.Integral) or leaf_nonzeros < 0:
        raise ValueError(f"leaf_nonzeros must be an integer >= 0 (0: constant leaves), got {leaf_nonzeros!r}")
    if isinstance(ridge, bool) or not isinstance(ridge, numbers.Real) or not ridge >= 0 or not math.isfinite(ridge):
        raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    if min_leaf_rows is None:
        min_leaf_rows = 5 * (int(leaf_nonzeros) + 1)
    if isinstance(min_leaf_rows, bool) or not isinstance(min_leaf_rows, numbers.Integral) or min_leaf_rows < 2:
        raise ValueError(f"min_leaf_rows must be an integer >= 2 or None, got {min_leaf_rows!r}")
    return int(leaf_nonzeros), float(ridge), selection, int(min_leaf_rows)


def _representatives(tree: ObliqueTree) -> torch.Tensor:
    """``[E, L]``: for each leaf, the reachable leaf its path ends at (a constant node, ``w = 0``,
    sends everything right iff ``0 > t``, whatever the leaf's own bit says)."""
    e, d = math.prod(tree.ensemble_shape), tree.depth
    constant = ~(tree.weight != 0).any(-1).reshape(e, -1)
    right_if_constant = (tree.threshold < 0).reshape(e, -1)
    leaf = torch.arange(2**d, device=tree.weight.device).expand(e, -1)
    node = torch.zeros_like(leaf)
    for level in range(d):
        bit = (leaf >> (d - 1 - level)) & 1
        right = torch.where(constant.gather(1, node), right_if_constant.gather(1, node).long(), bit)
        node = 2 * node + 1 + right
    return node - (2**d - 1)


def _statistics(z: torch.Tensor, y: torch.Tensor, leaf: torch.Tensor, n_leaves: int) -> torch.Tensor:
    """``M [E * L, w, w]`` with ``M[e * L + l] = Σ_{i: leaf[e, i] = l} u_i u_iᵀ``, ``u = [1, z, y]``
    (``w = 1 + D + K``), for the rows' leaves ``leaf [E, N]`` in each of ``E`` trees.

    Per tree the rows are sorted by leaf; a tree with few non-empty leaves for its rows sums each
    leaf's block with one matmul, any other with ``w`` sparse (leaf x row) products, so that neither
    a deep tree (many tiny leaves) nor a big data set (long leaves) costs more than ``O(N w^2)``; no
    ``N x w x w`` intermediate is ever made.
    """
    u = torch.cat([z.new_ones(z.shape[0], 1), z, y], 1)
    n, w = u.shape
    out = z.new_zeros(leaf.shape[0] * n_leaves, w, w)
    columns = torch.arange(n, device=z.device)
    for e in range(leaf.shape[0]):
        order = torch.argsort(leaf[e], stable=True)
        counts = torch.bincount(leaf[e], minlength=n_leaves)
        rows = u.index_select(0, order)
        block = out[e * n_leaves : (e + 1) * n_leaves]
        nonempty = (counts > 0).nonzero().flatten()
        if nonempty.numel() * _ROWS_PER_MATMUL <= n:
            parts = torch.split(rows, counts[nonempty].tolist())
            block[nonempty] = torch.stack([p.T @ p for p in parts])
        else:
            crow = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
            with warnings.catch_warnings():  # torch warns (once) that sparse CSR is in beta
                warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
                for i in range(w):
                    member = torch.sparse_csr_tensor(crow, columns, rows[:, i].contiguous(), size=(n_leaves, n),
                                                     check_invariants=False)
                    block[:, i] = member @ rows
    return out


def _solve_support(cov: torch.Tensor, cross: torch.Tensor, support: torch.Tensor, valid: torch.Tensor,
                   ridge: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Ridge fit restricted to a support: ``cov [B, D, D]``, ``cross [B, D]``, ``support [B, s]``
    (feature indices), ``valid [B, s]`` (unused slots are ignored) -> ``(beta [B, s], cholesky [B, s, s])``
    of ``(cov[S, S] + ridge I) beta = cross[S]``."""
    b, s = support.shape
    rows = cov.gather(1, support.unsqueeze(-1).expand(b, s, cov.shape[-1]))  # [B, s, D]
    a = rows.gather(2, support.unsqueeze(1).expand(b, s, s))  # [B, s, s]
    pair = valid.unsqueeze(-1) & valid.unsqueeze(-2)
    eye = torch.eye(s, dtype=cov.dtype, device=cov.device)
    a = torch.where(pair, a + ridge * eye, eye)  # an unused slot: a decoupled 1
    rhs = torch.where(valid, cross.gather(1, support), 0.0)
    chol, info = torch.linalg.cholesky_ex(a)
    bad = info != 0
    if bool(bad.any()):  # numerically singular (collinear features, no ridge): a tiny ridge
        jitter = 1e-10 * a[bad].diagonal(0, -2, -1).abs().mean(-1).clamp_min(1e-30)[:, None, None]
        retry, info = torch.linalg.cholesky_ex(a[bad] + jitter * eye)
        chol[bad] = torch.where((info == 0)[:, None, None], retry, eye)
        valid = valid.clone()
        valid[bad] &= (info == 0).unsqueeze(-1)  # still singular: no linear part
        rhs = torch.where(valid, rhs, 0.0)
    beta = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
    return torch.where(valid, beta, 0.0), chol


def _forward_selection(cov, cross, var, varies, k: int, ridge: float, allowed: torch.Tensor):
    """Greedy support of at most ``k`` features per problem (forward stepwise / orthogonal least
    squares): each step adds the feature with the largest drop ``r_j² / s_j`` of the penalised squared
    error, ``r_j`` the covariance of feature ``j`` with the current residual and ``s_j`` its variance
    not explained by the chosen features. ``cov [B, D, D]``, ``cross [B, D]``, ``var [B]``, ``varies
    [B, D]`` (the features that are not constant on the leaf), ``allowed [B]`` -> ``(support [B, k],
    valid [B, k])``; a problem stops early when no feature lowers its error."""
    b, d = cross.shape
    diag = cov.diagonal(0, -2, -1) + ridge  # [B, D]
    support = torch.zeros(b, k, dtype=torch.long, device=cov.device)
    valid = torch.zeros(b, k, dtype=torch.bool, device=cov.device)
    chosen = torch.zeros(b, d, dtype=torch.bool, device=cov.device)
    active = allowed.clone()
    for step in range(k):
        if step == 0:
            residual, unexplained = cross, diag
        else:
            sup, val = support[:, :step], valid[:, :step]
            beta, chol = _solve_support(cov, cross, sup, val, ridge)
            cols = torch.where(val.unsqueeze(1), cov.gather(2, sup.unsqueeze(1).expand(b, d, step)), 0.0)  # [B, D, s]
            residual = cross - (cols @ beta.unsqueeze(-1)).squeeze(-1)
            solved = torch.cholesky_solve(cols.transpose(1, 2), chol)  # [B, s, D] = A_S^-1 C_SD
            unexplained = diag - (cols * solved.transpose(1, 2)).sum(-1)
        ok = (unexplained > _COLLINEAR * diag) & ~chosen & varies
        gain = torch.where(ok, residual.square() / torch.where(ok, unexplained, 1.0), -1.0)
        best_gain, best = gain.max(-1)
        active = active & (best_gain > _NO_GAIN * var)
        support[:, step] = torch.where(active, best, 0)
        valid[:, step] = active
        chosen |= torch.nn.functional.one_hot(best, d).bool() & active.unsqueeze(-1)
        if not bool(active.any()):
            break
    return support, valid


def _largest_coefficients(cov, cross, varies, n_rows, k: int, ridge: float, allowed: torch.Tensor):
    """The ``k`` features with the largest standardised coefficients ``|beta_j| std_j`` of the ridge
    fit on all features (with ``ridge = 0``, a ridge of ``1e-9`` times the mean variance keeps a
    singular fit, a leaf with fewer rows than features, solvable); same arguments and results as
    :func:`_forward_selection`."""
    d = cross.shape[1]
    eye = torch.eye(d, dtype=cov.dtype, device=cov.device)
    varies_cov = torch.where(varies.unsqueeze(-1) & varies.unsqueeze(-2), cov, eye * varies.logical_not().unsqueeze(-1))
    jitter = max(ridge, 0.0) + 1e-9 * varies_cov.diagonal(0, -2, -1).mean(-1).clamp_min(1e-30)
    chol, info = torch.linalg.cholesky_ex(varies_cov + jitter[:, None, None] * eye)
    chol = torch.where((info == 0)[:, None, None], chol, eye)
    beta = torch.cholesky_solve(torch.where(varies, cross, 0.0).unsqueeze(-1), chol).squeeze(-1)
    spread = (cov.diagonal(0, -2, -1).clamp_min(0) / n_rows.clamp_min(1).unsqueeze(-1)).sqrt()
    score = torch.where(varies, beta.abs() * spread, -1.0)
    top, support = score.topk(k, -1)
    return support, (top > 0) & allowed.unsqueeze(-1)


def _leaf_models(stats: torch.Tensor, d: int, k_out: int, nonzeros: int, ridge: float, selection: str,
                 min_rows: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(count [G], weight [G, K, D], bias [G, K])`` in standardised coordinates from :func:`_statistics`."""
    g = stats.shape[0]
    count = stats[:, 0, 0]
    n = count.clamp_min(1)
    mean_z = stats[:, 0, 1 : 1 + d] / n[:, None]
    mean_y = stats[:, 0, 1 + d :] / n[:, None]
    szz = stats[:, 1 : 1 + d, 1 : 1 + d]
    szy = stats[:, 1 : 1 + d, 1 + d :]
    syy = stats[:, 1 + d :, 1 + d :].diagonal(0, -2, -1)
    cov = szz - count[:, None, None] * mean_z.unsqueeze(-1) * mean_z.unsqueeze(-2)
    cov = (cov + cov.transpose(1, 2)) / 2
    cross = szy - count[:, None, None] * mean_z.unsqueeze(-1) * mean_y.unsqueeze(-2)  # [G, D, K]
    var = (syy - count[:, None] * mean_y.square()).clamp_min(0)  # [G, K]
    weight = stats.new_zeros(g, k_out, d)
    k = min(nonzeros, d)
    if k > 0:
        # one problem per (leaf, action): [G * K, ...], in chunks
        problems = g * k_out
        for lo in range(0, problems, _CHUNK_GROUPS):
            idx = torch.arange(lo, min(lo + _CHUNK_GROUPS, problems), device=stats.device)
            leaf, out = idx // k_out, idx % k_out
            c, r, v = cov[leaf], cross[leaf, :, out], var[leaf, out]
            allowed = count[leaf] >= min_rows
            # a feature constant on the leaf (to rounding: z has unit variance over all rows) is never used
            varies = c.diagonal(0, -2, -1) > 1e-12 * count[leaf].unsqueeze(-1)
            if selection == "forward":
                support, valid = _forward_selection(c, r, v, varies, k, ridge, allowed)
            else:
                support, valid = _largest_coefficients(c, r, varies, count[leaf], k, ridge, allowed)
            beta, _ = _solve_support(c, r, support, valid, ridge)
            full = stats.new_zeros(idx.numel(), d).scatter_add_(1, support, beta)
            weight[leaf, out] = full
    bias = mean_y - (weight * mean_z.unsqueeze(1)).sum(-1)
    return count, weight, bias


def fit_linear_leaves(
    tree: ObliqueTree,
    observations,
    targets,
    *,
    leaf_nonzeros: int = LINEAR_DEFAULTS["leaf_nonzeros"],
    ridge: float = LINEAR_DEFAULTS["ridge"],
    selection: str = LINEAR_DEFAULTS["selection"],
    min_leaf_rows: int | None = LINEAR_DEFAULTS["min_leaf_rows"],
    action_low: Sequence[float] | None = None,
    action_high: Sequence[float] | None = None,
    num_threads: int | None = 1,
) -> ObliqueTree:
    """``tree`` (a regression tree or ensemble: its splits) with linear leaves fitted on the rows it routes.

    Each leaf ``l`` and action dimension ``k`` gets ``a_k = b_lk + w_lk · x`` with at most
    ``leaf_nonzeros`` non-zero weights, chosen by ``selection`` and fitted by ridge least squares on
    the leaf's rows (``ridge`` penalises the coefficients of the observations standardised over all
    rows, so it shrinks the fits of leaves with few rows and fades with many; ``ridge=0`` is plain
    least squares). A leaf with fewer than ``min_leaf_rows`` rows keeps a constant (the mean of its
    rows; a leaf without rows keeps the tree's value), and so does any action dimension no feature
    helps. Leaves that no row can reach (below a pass-through node) take the model of the leaf their
    path ends at. The fit is clipped to ``action_low``/``action_high`` (only when acting: the
    least-squares fit itself is unclipped).

    Args:
        tree: a regression :class:`ObliqueTree` with ``D`` features and ``K`` outputs (``[*E]``).
        observations: ``[N, D]`` rows (every tree of an ensemble routes all of them).
        targets: ``[N]`` or ``[N, K]``, the actions to fit.
        leaf_nonzeros, ridge, selection, min_leaf_rows: see :data:`LINEAR_DEFAULTS`.
        action_low / action_high: ``K`` bounds to clip the tree's output to (both or neither; default:
            the tree's own).
        num_threads: torch intra-op threads during the fit, restored afterwards (``None`` keeps the
            current setting); one is fastest for these many small operations.

    Returns:
        A tree with ``leaf_weight [*E, 2**d, K, D]`` (of ``tree``'s dtype) and the same splits.

    Example:
        >>> x = torch.randn(2000, 3, generator=torch.Generator().manual_seed(0))
        >>> y = torch.where(x[:, :1] > 0, 2 * x[:, 1:2], -x[:, 2:3])      # a linear law per side
        >>> split = ObliqueTree(torch.tensor([[1.0, 0.0, 0.0]]), torch.zeros(1), torch.zeros(2, 1),
        ...                     kind="regression")
        >>> tree = fit_linear_leaves(split, x, y, leaf_nonzeros=1, ridge=0.0)
        >>> tree.leaf_weight.squeeze(1).tolist()
        [[0.0, 0.0, -1.0], [0.0, 2.0, 0.0]]
    """
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"tree must be an ObliqueTree, got {type(tree).__name__}")
    if tree.kind != "regression":
        raise ValueError("linear leaves need a regression tree (continuous actions); this tree is a "
                         "classification tree")
    nonzeros, ridge, selection, min_rows = _check_options(leaf_nonzeros, ridge, selection, min_leaf_rows)
    x = as_observations(observations)
    y, _ = as_targets(targets, x.shape[0], task="regression", n_classes=None)
    if x.shape[1] != tree.n_features or y.shape[1] != tree.n_outputs:
        raise ValueError(f"the tree reads {tree.n_features} features and has {tree.n_outputs} outputs; got "
                         f"observations [N, {x.shape[1]}] and targets [N, {y.shape[1]}]")
    x, y = x.to(tree.weight.device), y.to(tree.weight.device)
    n, d = x.shape
    k_out, n_leaves, e = y.shape[1], tree.n_leaves, math.prod(tree.ensemble_shape)
    with torch.no_grad(), torch_threads(num_threads):
        leaf = tree.leaf_index(x.expand(*tree.ensemble_shape, n, d)).reshape(e, n)
        xd = x.double()
        shift = xd.mean(0)
        scale = xd.std(0, correction=0)
        scale = torch.where(scale > 0, scale, 1.0)
        z = (xd - shift) / scale
        stats = _statistics(z, y.double(), leaf, n_leaves)
        count, weight_z, bias_z = _leaf_models(stats, d, k_out, nonzeros, ridge, selection, min_rows)
        # back to raw observations: w·z = (w / scale)·x - (w / scale)·shift
        weight = weight_z / scale
        bias = bias_z - (weight * shift).sum(-1)
        old = tree.leaf_value.detach().reshape(e * n_leaves, k_out).double()
        bias = torch.where((count > 0).unsqueeze(-1), bias, old)
        rep = (_representatives(tree) + (torch.arange(e, device=leaf.device) * n_leaves).unsqueeze(-1)).reshape(-1)
        weight, bias = weight[rep], bias[rep]
    dtype, ens = tree.weight.dtype, tree.ensemble_shape
    meta = {**tree._meta(), "action_low": action_low, "action_high": action_high}
    if action_low is None and action_high is None:
        meta["action_low"], meta["action_high"] = tree.action_low, tree.action_high
    return ObliqueTree(tree.weight.detach(), tree.threshold.detach(), bias.to(dtype).reshape(*ens, n_leaves, k_out),
                       leaf_weight=weight.to(dtype).reshape(*ens, n_leaves, k_out, d), **meta)


def fit_linear(
    observations,
    targets,
    *,
    depth: int,
    n_trees: int | None = None,
    task: str = "regression",
    seed: int | Sequence[int],
    n_classes: int | None = None,
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
    leaf_nonzeros: int = LINEAR_DEFAULTS["leaf_nonzeros"],
    ridge: float = LINEAR_DEFAULTS["ridge"],
    selection: str = LINEAR_DEFAULTS["selection"],
    min_leaf_rows: int | None = LINEAR_DEFAULTS["min_leaf_rows"],
    action_low: Sequence[float] | None = None,
    action_high: Sequence[float] | None = None,
    backend: str = "auto",
    num_threads: int | None = 1,
    kernel_threads: int | None = None,
    **hyperparameters,
) -> ObliqueTree:
    """Fit ``n_trees`` oblique trees with sparse linear leaves: OPCT splits, then :func:`fit_linear_leaves`.

    Same signature and result layout as :func:`~torchrl_trees.fitting.fit_opct` (so the three fitters
    are interchangeable in the pipeline), for regression only: the splits are
    ``fit_opct(..., task="regression", **hyperparameters)``, the leaves least-squares fits with at
    most ``leaf_nonzeros`` non-zero weights per action dimension, clipped to ``action_low`` /
    ``action_high`` when given (``distill`` passes the env's bounds).

    Args:
        task: must be ``"regression"`` (continuous actions); anything else is refused.
        n_classes: must be ``None`` (there are no classes).
        leaf_nonzeros, ridge, selection, min_leaf_rows: the leaves' options
            (:data:`LINEAR_DEFAULTS`, :func:`fit_linear_leaves`).
        action_low / action_high: ``K`` bounds of the action (both or neither).
        **hyperparameters: OPCT's (:data:`~torchrl_trees.fitting.OPCT_DEFAULTS`), for the splits.
        The other arguments are those of :func:`~torchrl_trees.fitting.fit_opct`.

    Returns:
        An :class:`ObliqueTree` (float32) with ensemble shape ``[T]`` and ``leaf_weight [T, 2**d, K, D]``.

    Example:
        >>> x = torch.randn(3000, 2, generator=torch.Generator().manual_seed(0))
        >>> y = torch.where(x[:, :1] > 0, 1.5, -1.5) + 0.5 * x[:, 1:]
        >>> tree = fit_linear(x, y, depth=1, seed=0, leaf_nonzeros=1, action_low=[-2.0], action_high=[2.0])
        >>> tree.leaf_weight.shape, tree.n_parameters().tolist()     # 1 split (3) + 2 biases + 2 weights
        (torch.Size([1, 2, 1, 2]), [7])
        >>> print(tree[0].to_text(precision=2))
        if x[0] + 0.1*x[1] <= 0.015:
            action = clip(0.38*x[1] - 1.4, -2, 2)
        else:
            action = clip(0.38*x[1] + 1.4, -2, 2)
    """
    if task != "regression":
        raise ValueError(f"linear leaves compute continuous actions: fit_linear needs task='regression', got "
                         f"{task!r} (use tree='opct' or 'cart' for discrete actions)")
    if n_classes is not None:
        raise ValueError(f"n_classes={n_classes!r}: linear leaves are for regression, which has no classes")
    options = _check_options(leaf_nonzeros, ridge, selection, min_leaf_rows)
    with torch_threads(num_threads):
        splits = fit_opct(observations, targets, depth=depth, n_trees=n_trees, task="regression", seed=seed,
                          feature_names=feature_names, action_names=action_names, backend=backend,
                          num_threads=None, kernel_threads=kernel_threads, **hyperparameters)
        return fit_linear_leaves(splits, observations, targets, leaf_nonzeros=options[0], ridge=options[1],
                                 selection=options[2], min_leaf_rows=min_leaf_rows, action_low=action_low,
                                 action_high=action_high, num_threads=None)
