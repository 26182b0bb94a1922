"""OPCT: oblique predictive clustering trees (Stepišnik & Kocev 2021, the ``spyct`` package) in torch.

All nodes of one tree level, of all ``T`` trees, are optimised together as one batched problem.
The (tree, sample) pairs stay sorted by node ("segment") from level to level (a stable O(M)
partition), so every node's samples are one contiguous range. Two interchangeable node optimisers:

- ``backend="c"`` (default on CPU when the kernel can be built): ``_opct_kernel.c`` runs spyct's
  whole Adam loop for each node in its own aligned buffers (nodes split between threads, vectorised
  over samples), with the same floats on every CPU.
- ``backend="torch"`` (any device): per-node sums are sparse-matrix products and every node has
  its own Adam state and early-stop flag; a stopped node is frozen and later leaves the batch.

Either way a node's result never depends on which other nodes (or trees) share its batch.

Same tree on every CPU (``backend="c"``): the initial weights come from each tree's own PCG64
stream through IEEE-exact arithmetic (:func:`~torchrl_trees.fitting.seeds.standard_normal`, not
``torch.randn``, whose AVX2 / AVX-512 kernels round differently), and the grower's own reductions
are fixed-order (:func:`_ordered_sum`, ``index_add_``, ``bincount``) rather than torch's
reductions, whose order follows the CPU's vector width; everything else is elementwise (correctly
rounded everywhere) or the compiled kernel. The torch backend's node optimiser keeps torch's
sparse products and ``sigmoid``, so its trees may differ in the last bits between CPUs.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence

import numpy as np
import torch

from torchrl_trees.fitting import _kernel
from torchrl_trees.fitting._inputs import fit_inputs
from torchrl_trees.fitting.seeds import standard_normal, tree_seeds
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.native.build import FIX
from torchrl_trees.native.threads import available_cpus, torch_threads

__all__ = ["OPCT_DEFAULTS", "fit_opct"]

log = logging.getLogger(__name__)

#: spyct's code defaults (``spyct.Model``), which the paper uses unchanged, and ``score_tol`` (ours,
#: off by default): > 0 also stops a node's Adam loop once its soft-split score has not risen above
#: ``(1 + score_tol)`` times its best for :data:`SCORE_PATIENCE` iterations in a row (with spyct's
#: rule alone nearly every node runs all ``max_iter`` iterations); ``split_subsample`` (ours, off:
#: 0): a node with more rows learns its split on that many of them, drawn without replacement by
#: its own random stream (the tree's seed, level and node); the split is then applied to all its rows;
#: ``direction_tol`` (ours, off: 0): > 0 also stops a node once :data:`SCORE_PATIENCE` Adam steps in a
#: row each turned its hyperplane ``[w, b]`` by less than this (``1 - cos`` of the angle): the hard
#: split has settled, while the soft score (and so ``score_tol``) keeps rising with the weights' scale.
OPCT_DEFAULTS: dict[str, float] = {
    "max_iter": 100,  # Adam iterations per node at most
    "lr": 0.1,  # Adam learning rate
    "C": 10.0,  # L½ penalty strength is 1 / C
    "tol": 1e-2,  # stop a node when mean |Δw| / lr < tol
    "eps": 1e-8,  # init scale, Adam eps, denominators, zero-weight cut (2 eps)
    "adam_beta1": 0.9,
    "adam_beta2": 0.999,
    "min_examples_to_split": 2,
    "min_impurity_decrease": 0.05,  # a child's relative impurity must fall below 1 - this
    "score_tol": 0.0,  # not spyct's: > 0 stops a node whose score stalls (see above)
    "split_subsample": 0,  # not spyct's: > 0 learns a larger node's split on this many of its rows
    "direction_tol": 0.0,  # not spyct's: > 0 stops a node whose hyperplane has settled (see above)
}

#: iterations without a relative score gain above ``score_tol`` that stop a node (``score_tol > 0``)
SCORE_PATIENCE = 5


def _check_hyperparameters(hp: dict) -> dict:
    unknown = set(hp) - set(OPCT_DEFAULTS)
    if unknown:
        raise TypeError(
            f"unknown OPCT hyperparameter(s) {sorted(unknown)}; valid ones: {sorted(OPCT_DEFAULTS)}"
        )
    out = {**OPCT_DEFAULTS, **hp}
    for key, low in (("max_iter", 1), ("min_examples_to_split", 1), ("split_subsample", 0)):
        if int(out[key]) != out[key] or out[key] < low:
            raise ValueError(f"{key} must be an integer >= {low}{' (0: all rows)' if low == 0 else ''}, "
                             f"got {out[key]!r}")
        out[key] = int(out[key])
    for key in ("lr", "C", "eps"):
        if not out[key] > 0:
            raise ValueError(f"{key} must be > 0, got {out[key]!r}")
    for key in ("adam_beta1", "adam_beta2"):
        if not 0 <= out[key] < 1:
            raise ValueError(f"{key} must be in [0, 1), got {out[key]!r}")
    for key in ("tol", "score_tol", "direction_tol"):
        if not out[key] >= 0:
            raise ValueError(f"{key} must be >= 0, got {out[key]!r}")
    if not 0 <= out["min_impurity_decrease"] <= 1:
        raise ValueError(f"min_impurity_decrease must be in [0, 1], got {out['min_impurity_decrease']!r}")
    return out


# ---------------------------------------------------------------------------- segment helpers
def _ordered_sum(a: torch.Tensor) -> torch.Tensor:
    """``a.sum(-1)`` added left to right: elementwise adds, so the same floats on every CPU (torch's
    reductions pick their summation order by the CPU's vector width)."""
    out = a[..., 0]
    for j in range(1, a.shape[-1]):
        out = out + a[..., j]
    return out


def _ordered_dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise ``(a * b).sum(-1)`` added left to right (see :func:`_ordered_sum`)."""
    return _ordered_sum(a * b)


def _segment_sum(seg: torch.Tensor, values: torch.Tensor, n_seg: int) -> torch.Tensor:
    """Per-segment sums of ``values [M, F]`` with segment ids ``seg [M]`` (any order) -> ``[n_seg, F]``."""
    f = values.shape[1]
    flat = (seg[:, None] * f + torch.arange(f, device=seg.device)).reshape(-1)
    out = torch.zeros(n_seg * f, dtype=values.dtype, device=values.device)
    return out.index_add_(0, flat, values.reshape(-1)).view(n_seg, f)


def _segment_stats(seg: torch.Tensor, values: torch.Tensor, n_seg: int, counts: torch.Tensor):
    """Per-segment mean and population std (two-pass, float64) of ``values [M, F]``."""
    v = values.double()
    n = counts.clamp_min(1).double()[:, None]
    mean = _segment_sum(seg, v, n_seg) / n
    var = _segment_sum(seg, (v - mean[seg]) ** 2, n_seg) / n
    return mean, var.sqrt()


def _target_stats(seg: torch.Tensor, n_seg: int, counts: torch.Tensor, k: int, cls: torch.Tensor | None,
                  y: torch.Tensor, smp: torch.Tensor):
    """Per-segment ``(mean, std) [n_seg, K]`` float64 of the rows' targets: the class frequencies ``f``
    of their classes ``cls`` and ``sqrt(f (1 - f))``, else (``cls`` None) :func:`_segment_stats` of
    rows ``smp`` of ``y``."""
    if cls is None:
        return _segment_stats(seg, _take(y, smp), n_seg, counts)
    mean = torch.bincount(seg * k + cls, minlength=n_seg * k).view(n_seg, k).double()
    mean = mean / counts.clamp_min(1).double()[:, None]
    return mean, (mean * (1 - mean)).sqrt()


def _split_rows(counts: torch.Tensor, limit: int, node_seeds: Sequence) -> torch.Tensor:
    """Positions, among rows sorted by node (``counts [G]`` each), that learn the nodes' splits:
    every row of a node with at most ``limit``, and ``limit`` rows drawn without replacement (kept
    in order) from a larger node ``g``, by ``PCG64(node_seeds[g])``."""
    keep = torch.ones(int(counts.sum()), dtype=torch.bool, device=counts.device)
    offsets = (counts.cumsum(0) - counts).tolist()
    for g in (counts > limit).nonzero().flatten().tolist():
        c, o = int(counts[g]), offsets[g]
        chosen = np.random.Generator(np.random.PCG64(node_seeds[g])).choice(c, limit, replace=False)
        keep[o:o + c] = False
        keep[o + torch.from_numpy(chosen).to(counts.device)] = True
    return keep.nonzero().flatten()


#: with the C kernel, also route, partition and summarise a level's rows in C: the same floats as
#: the torch code below (tested by switching this off), a third less time for a fit
_C_BOOKKEEPING = True


def _segments(counts: torch.Tensor) -> torch.Tensor:
    """The segment id of each row of rows sorted by segment (``counts [G]`` each)."""
    return torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts)


def _take(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``t[idx]`` along dim 0 (``index_select`` is several times faster than ``t[idx]`` on CPU)."""
    return t.index_select(0, idx)


def _stable_partition(order, counts, right, counts_next):
    """Re-sort ``order`` (sorted by segment ``s``, ``counts [G]`` samples each) by child
    ``2 s + right``, stably (lefts keep their order, then rights), in O(M)."""
    is_r = right.long()
    before_r = torch.cumsum(is_r, 0) - is_r  # rights before position i
    before_l = torch.arange(order.numel(), device=order.device) - before_r  # lefts before i
    nz = (counts > 0).nonzero().flatten()
    cnt = _take(counts, nz)
    start = torch.cumsum(cnt, 0) - cnt  # first position of each non-empty segment
    start_next = torch.cumsum(counts_next, 0) - counts_next
    base_l = _take(start_next, 2 * nz) - _take(before_l, start)
    base_r = _take(start_next, 2 * nz + 1) - _take(before_r, start)
    seg = _segments(cnt)
    dest = torch.where(right, _take(base_r, seg) + before_r, _take(base_l, seg) + before_l)
    return torch.empty_like(order).index_copy_(0, dest, order)


class _Csr:
    """The 0/1 segment-membership matrix ``[G, M]`` of samples sorted by segment, for fast sums."""

    def __init__(self, counts: torch.Tensor, dtype: torch.dtype):
        m = int(counts.sum())
        self.crow = torch.cat([counts.new_zeros(1), counts.cumsum(0)]).to(torch.int32)
        self.col = torch.arange(m, device=counts.device, dtype=torch.int32)
        self.shape = (counts.numel(), m)
        with warnings.catch_warnings():  # torch warns (once) that sparse CSR is in beta
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
            self.ones = self.matrix(torch.ones(m, dtype=dtype, device=counts.device))

    def matrix(self, values: torch.Tensor) -> torch.Tensor:
        return torch.sparse_csr_tensor(self.crow, self.col, values, size=self.shape, check_invariants=False)

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """``[M, F] -> [G, F]`` (or ``[M] -> [G]``)."""
        return self.ones @ values

    def weighted_sum(self, weight: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """``Σ_i weight_i values_i`` per segment: ``[M], [M, F] -> [G, F]``."""
        return self.matrix(weight) @ values


def _projector(xs: torch.Tensor, seg: torch.Tensor, n_seg: int) -> torch.Tensor:
    """Block matrix ``P [M, G*(D+1)]`` with ``P @ w.flatten() == (xs * w[seg]).sum(-1)``."""
    m, d1 = xs.shape
    crow = torch.arange(0, m * d1 + 1, d1, device=xs.device, dtype=torch.int32)
    col = (seg[:, None] * d1 + torch.arange(d1, device=xs.device)).reshape(-1).to(torch.int32)
    return torch.sparse_csr_tensor(crow, col, xs.reshape(-1), size=(m, n_seg * d1), check_invariants=False)


def _rowdot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise dot product ``[M, F], [M, F] -> [M]``."""
    return torch.einsum("mf,mf->m", a, b)


# ---------------------------------------------------------------------------- one level's splits
def _median_per_segment(values: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """numpy-style median (mean of the two middle values) of each segment of a sorted-by-segment [M]."""
    seg = _segments(counts)
    order = torch.argsort(values, stable=True)
    order = order[torch.argsort(seg[order], stable=True)]
    srt = values[order]
    start = torch.cat([counts.new_zeros(1), counts.cumsum(0)[:-1]])
    lo = srt[start + (counts - 1) // 2]
    hi = srt[start + counts // 2]
    return (lo + hi) / 2


class _Targets:
    """The standardised targets of the working set, dense ``[M, K]`` or as class labels.

    With labels (one-hot targets), ``ys_ik = (onehot_ik - m_gk) / s_gk`` is never materialised:
    per-node sums come from per-(node, class) sums and ``ys_i · v_g`` is a table lookup.
    """

    def __init__(self, seg, counts, ys=None, labels=None, mean=None, std=None):
        self.seg, self.counts = seg, counts
        self.ys, self.labels, self.mean, self.std = ys, labels, mean, std
        g = counts.numel()
        self.csr = _Csr(counts, (ys if labels is None else mean).dtype)
        if labels is None:
            self.total = self.csr.sum(ys)
        else:
            self.k = k = mean.shape[1]
            self.key = seg * k + labels  # sorted: samples are ordered by (segment, class)
            n_k = torch.bincount(self.key, minlength=g * k)
            self.key_csr = _Csr(n_k, mean.dtype)
            self.total = (n_k.view(g, k).to(mean.dtype) - mean * counts[:, None].to(mean.dtype)) / std

    def keep(self, keep_sample: torch.Tensor, keep_seg: torch.Tensor) -> _Targets:
        remap = torch.cumsum(keep_seg, 0) - 1
        seg = remap[self.seg[keep_sample]]
        counts = self.counts[keep_seg]
        if self.labels is None:
            return _Targets(seg, counts, ys=self.ys[keep_sample])
        return _Targets(seg, counts, labels=self.labels[keep_sample], mean=self.mean[keep_seg], std=self.std[keep_seg])

    def right_sums(self, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Σ_i r_i [G], Σ_i r_i ys_i [G, K])``."""
        if self.labels is None:
            sums = self.csr.sum(torch.cat([right[:, None], right[:, None] * self.ys], 1))
            return sums[:, 0], sums[:, 1:]
        per_class = (self.key_csr.ones @ right).view(-1, self.k)
        r = per_class.sum(-1)
        return r, (per_class - self.mean * r[:, None]) / self.std

    def coefficient(self, diff: torch.Tensor, sq: torch.Tensor) -> torch.Tensor:
        """``2 ys_i · diff_g - sq_g`` per sample ``[M]``."""
        if self.labels is None:
            return 2.0 * _rowdot(self.ys, diff[self.seg]) - sq[self.seg]
        scaled = diff / self.std
        table = 2.0 * scaled - (2.0 * (self.mean * scaled).sum(-1) + sq)[:, None]
        return table.reshape(-1)[self.key]


def _optimise_splits(xs: torch.Tensor, targets: _Targets, wb: torch.Tensor, hp: dict):
    """spyct's GradSplitter for ``G`` nodes at once: standardised inputs with a bias column
    ``xs [M, D+1]`` sorted by segment, their standardised ``targets`` and the initial weights and
    bias ``wb [G, D+1]`` (median-centred, L2-normalised; updated in place) -> the optimised ``wb``
    and the number of iterations each node ran ``[G]``.

    A node that meets the stopping rule is frozen (no more updates of its weights or Adam moments);
    its samples leave the working set once the frozen share is large enough to be worth a rebuild.
    """
    lr, eps, b1, b2 = hp["lr"], hp["eps"], hp["adam_beta1"], hp["adam_beta2"]
    reg, tol = 1.0 / hp["C"], hp["tol"]
    n_seg, d1 = wb.shape
    m1 = torch.zeros_like(wb)
    m2 = torch.zeros_like(wb)
    iters = torch.zeros(n_seg, dtype=torch.long, device=wb.device)

    run_idx = torch.arange(n_seg, device=wb.device)  # working-set segment -> node
    live = torch.ones(n_seg, dtype=torch.bool, device=wb.device)  # per working-set segment
    x_r, t_r = xs, targets
    proj = _projector(x_r, t_r.seg, n_seg)
    n_r = t_r.counts.to(xs.dtype)
    dead_samples = 0
    b1t = b2t = 1.0
    score_tol, dir_tol = hp.get("score_tol", 0.0), hp.get("direction_tol", 0.0)
    best_score = torch.full((n_seg,), -1.0, dtype=torch.float64, device=wb.device)  # per node
    stalled = torch.zeros(n_seg, dtype=torch.long, device=wb.device)
    settled = torch.zeros(n_seg, dtype=torch.long, device=wb.device)
    for it in range(hp["max_iter"]):
        b1t *= b1
        b2t *= b2
        w = wb[run_idx]
        right = torch.sigmoid((proj @ w.reshape(-1)).double()).to(xs.dtype)
        r_sum, sr = t_r.right_sums(right)
        n_right = r_sum + eps
        n_left = (n_r - r_sum) + eps
        p_right = sr / n_right[:, None]
        p_left = (t_r.total - sr) / n_left[:, None]
        diff = p_right - p_left
        sq = (p_right * p_right).sum(-1) - (p_left * p_left).sum(-1)
        stall_stop = torch.zeros_like(live)
        if score_tol > 0:  # the kernel's score stall rule (see OPCT_DEFAULTS)
            score = ((sr * p_right).sum(-1) + ((t_r.total - sr) * p_left).sum(-1)).double()
            best = best_score[run_idx]
            gain = (score > best * (1 + score_tol)) | (it == 0)
            best_score[run_idx] = torch.where(gain & live, torch.maximum(score, best), best)
            stalled[run_idx] = torch.where(live, torch.where(gain, 0, stalled[run_idx] + 1), stalled[run_idx])
            stall_stop = live & (stalled[run_idx] >= SCORE_PATIENCE)
        # d score / d right_i times d right_i / d proj_i (score = Σ_children n_c |p_c|², maximised)
        coef = t_r.coefficient(diff, sq) * (right * (1.0 - right))
        grad = t_r.csr.weighted_sum(coef, x_r)
        # L½ penalty: score -= reg (Σ_j sqrt|w_j|)² / (D+1); spyct's (sub)gradient, bias excluded
        absw = w.abs()
        norm = absw.sqrt().sum(-1, keepdim=True).square() / d1
        pen = torch.where(absw > 0, (norm / absw.clamp_min(1e-38)).sqrt(), 0.0) * torch.sign(w)
        pen[:, -1] = 0.0
        grad = grad - reg * pen
        # Adam ascent step with spyct's "no sign flip" rule
        mm1 = b1 * m1[run_idx] + (1 - b1) * grad
        mm2 = b2 * m2[run_idx] + (1 - b2) * grad * grad
        delta = lr * (mm1 / (1 - b1t)) / ((mm2 / (1 - b2t)).sqrt() + eps)
        delta = torch.where((w > 0) & (w + delta < 0), -w - eps, delta)
        delta = torch.where((w < 0) & (w + delta > 0), -w + eps, delta)
        dir_stop = torch.zeros_like(live)
        if dir_tol > 0:  # the kernel's settled-direction rule: 1 - cos between [w, b] and after the step
            a, b = w.double(), (w + delta).double()
            na, nb = (a * a).sum(-1), (b * b).sum(-1)
            moved = torch.where((na > 0) & (nb > 0), 1 - (a * b).sum(-1) / (na * nb).sqrt(), 1.0)
            settled[run_idx] = torch.where(live, torch.where(moved < dir_tol, settled[run_idx] + 1, 0),
                                           settled[run_idx])
            dir_stop = live & (settled[run_idx] >= SCORE_PATIENCE)
        step = live & ~stall_stop  # a stalled node stops before this step
        upd = run_idx[step]
        wb[upd] = (w + delta)[step]
        m1[upd] = mm1[step]
        m2[upd] = mm2[step]
        iters[upd] = it + 1
        stop = stall_stop | dir_stop | (live & (delta.abs().sum(-1) / (d1 * lr) < tol))
        if bool(stop.any()):
            live = live & ~stop
            if not bool(live.any()):
                break
            dead_samples += int(t_r.counts[stop].sum())
            if dead_samples * 4 > x_r.shape[0]:  # rebuild the working set without frozen nodes
                keep = live[t_r.seg]
                x_r, t_r = x_r[keep], t_r.keep(keep, live)
                run_idx, live = run_idx[live], live[live]
                proj = _projector(x_r, t_r.seg, run_idx.numel())
                n_r = t_r.counts.to(xs.dtype)
                dead_samples = 0
    return wb, iters


def _torch_node_splits(xr, cseg, ccount, wb, hp, ys_mean, ys_std, yr=None, labels=None, warm=False):
    """The pure-torch counterpart of ``_kernel.optimise`` (same arguments and results)."""
    # per-node mean and population std (two-pass) of the inputs
    csr, xd, n = _Csr(ccount, torch.float64), xr.double(), ccount.clamp_min(1).double()[:, None]
    x_mean = csr.sum(xd) / n
    x_std = (csr.sum((xd - x_mean[cseg]) ** 2) / n).sqrt()
    x_std = torch.where(x_std > 0, x_std, 1.0)  # only an exactly constant feature is left as is
    xs = (xr - x_mean.to(xr.dtype)[cseg]) / x_std.to(xr.dtype)[cseg]
    xs = torch.cat([xs, torch.ones_like(xs[:, :1])], 1)
    wb = wb.clone()
    started = torch.isfinite(wb[:, -1]) if warm else torch.zeros(len(wb), dtype=torch.bool)
    given = wb[started].double()  # warm starts: the raw [w, -t], into each node's standardised units
    wb[:, -1] = torch.where(started, 0.0, wb[:, -1])
    wb[:, -1] = -_median_per_segment(_rowdot(xs, wb[cseg]), ccount)
    if bool(started.any()):
        bias = given[:, -1] + (given[:, :-1] * x_mean[started]).sum(-1)
        wb[started] = torch.cat([given[:, :-1] * x_std[started], bias[:, None]], 1).to(wb.dtype)
    wb = wb / wb.norm(dim=-1, keepdim=True)
    if labels is None:
        targets = _Targets(cseg, ccount, ys=(yr - ys_mean[cseg]) / ys_std[cseg])
    else:  # the per-(node, class) sums want samples ordered by (node, class)
        o = torch.argsort(labels, stable=True)
        o = o[torch.argsort(cseg[o], stable=True)]
        xs, cseg = xs[o], cseg[o]
        targets = _Targets(cseg, ccount, labels=labels[o], mean=ys_mean, std=ys_std)
    wb, iters = _optimise_splits(xs, targets, wb, hp)
    return wb, iters, x_mean, x_std


# ---------------------------------------------------------------------------- the grower
def _use_c_kernel(backend: str, x: torch.Tensor, width: int, k: int) -> bool:
    if backend not in ("auto", "c", "torch"):
        raise ValueError(f"backend must be 'auto', 'c' or 'torch', got {backend!r}")
    if backend == "torch":
        return False
    fits = x.device.type == "cpu" and max(width, k) <= _kernel.MAX_WIDTH
    if backend == "c":
        if not fits:
            raise ValueError(
                f"backend='c' needs CPU tensors and D + 1, K <= {_kernel.MAX_WIDTH}; "
                f"got device {x.device}, D + 1 = {width}, K = {k} (use backend='torch')"
            )
        if _kernel.load() is None:
            raise RuntimeError(
                f"backend='c': the compiled OPCT kernel is unavailable ({_kernel.unavailable_reason()}); "
                f"{FIX}, or use backend='torch'"
            )
        return True
    return fits and _kernel.load() is not None


def fit_opct(
    observations,
    targets,
    *,
    depth: int,
    n_trees: int | None = None,
    task: str = "classification",
    seed: int | Sequence[int],
    n_classes: int | None = None,
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
    backend: str = "auto",
    num_threads: int | None = 1,
    kernel_threads: int | None = None,
    warm_start: ObliqueTree | None = None,
    **hyperparameters,
) -> ObliqueTree:
    """Fit ``n_trees`` oblique predictive clustering trees (spyct's algorithm) at once.

    Every node standardises its samples, starts from a near-zero random hyperplane through the
    median, and minimises the variance of the standardised targets in the two *soft* children
    (sigmoid membership) plus an L½ penalty with Adam; the hard split ``w·x > t`` is then mapped back
    to raw observations. A node splits only if it has ``min_examples_to_split`` samples, impure
    targets, two non-empty children and a child whose relative impurity (mean over targets of
    std(child)/std(node)) is below ``1 - min_impurity_decrease``; otherwise it is a pass-through node.
    Leaves hold the mean target (class frequencies for classification). The ``n_trees`` trees differ
    only by their random initialisation; all nodes of a level of all trees are fitted as one batch.
    The fit does not depend on the scale of features or targets: a feature is ignored at a node only
    where it is exactly constant, and a target counts as pure at a node when its spread there is
    below ``eps`` times its spread over all samples.

    Args:
        observations: ``[N, D]`` inputs (tensor or array-like, finite).
        targets: classification: class indices ``[N]`` (int) or scores / one-hot / probabilities
            ``[N, K]``; regression: ``[N]`` (then ``K = 1``) or ``[N, K]``.
        depth: maximum tree depth ``d >= 1`` (the tree has ``2**d - 1`` split slots).
        n_trees: number of trees ``T`` (default 1, or ``len(seed)`` for a seed sequence).
        task: ``"classification"`` or ``"regression"``.
        seed: an int (expanded with :func:`tree_seeds`) or one seed per tree.
        n_classes: ``K`` for class-index targets (default ``max(targets) + 1``), so that a data set
            missing a class still gives ``K`` outputs.
        feature_names, action_names: passed on to the :class:`ObliqueTree`.
        num_threads: torch intra-op threads during the fit, restored afterwards (``None`` keeps
            the current setting); the tree does not depend on it. The default 1 is deliberate: the
            grower is many medium-sized ops, and on a loaded machine more threads mostly wait.
        kernel_threads: Python threads the compiled node optimiser (``backend="c"``) splits each
            level's nodes between (each node runs whole on one thread: the tree does not depend on
            it). ``None`` (default): the CPUs this process may run on (``os.sched_getaffinity``),
            with at least :data:`ROWS_PER_KERNEL_THREAD` rows per thread (else fewer threads).
        backend: ``"c"``: the compiled node optimiser (CPU; built on first use with the system C
            compiler, or ahead of time with ``python -m torchrl_trees.fitting``), ``"torch"``: pure
            torch (any device, ~10x slower on CPU), ``"auto"``: ``"c"`` when it can be used (else it
            warns once and uses ``"torch"``). With ``"c"`` a seed gives the bit-identical tree on
            every CPU (any instruction set, ``num_threads`` or ``kernel_threads``); ``"torch"``'s
            reductions may round differently between CPUs. The backends run the same algorithm and
            initial draws and differ by float32 summation order only: about 9 trees in 10 (in the
            tests) have the same splits and leaves, up to ~1e-4 (relative); at an ill-conditioned
            node Adam can amplify the difference into another hyperplane, and the subtree differs.
        warm_start: trees of the same depth and observation size (``T`` of them, or one for all)
            whose splits start the optimisation of the nodes at the same places: where tree ``t``
            of ``warm_start`` splits at a node, that node's Adam loop starts from its hyperplane
            (in the node's own standardised units, L2-normalised as spyct's start) instead of a
            random one; other nodes start as usual. For ITER's refits on data that grew by a few
            percent (``distill(tree_kwargs={"warm_start": True})``), with ``direction_tol`` to stop
            such a node once its hyperplane has settled. ``None`` (default): spyct's start everywhere.
        **hyperparameters: overrides of :data:`OPCT_DEFAULTS`: spyct's, and two of ours, off by
            default, for a faster fit whose trees differ from spyct's: ``score_tol`` (e.g. ``0.01``:
            stop a node whose score stalls) and ``split_subsample`` (e.g. ``4000``: learn a larger
            node's split on that many rows).

    Returns:
        An :class:`ObliqueTree` (float32) with ensemble shape ``[T]``: ``weight [T, 2**d-1, D]``,
        ``threshold [T, 2**d-1]``, ``leaf_value [T, 2**d, K]``.

    Example:
        >>> x = torch.randn(500, 3, generator=torch.Generator().manual_seed(0))
        >>> y = (x @ torch.tensor([1.0, -2.0, 0.5]) > 0).long()
        >>> tree = fit_opct(x, y, depth=1, n_trees=2, seed=0)
        >>> tree.weight.shape, tree.leaf_value.shape
        (torch.Size([2, 1, 3]), torch.Size([2, 2, 2]))
        >>> # training accuracy per tree: trees differ by their initialisation (keep the best)
        >>> (tree(x.expand(2, -1, -1)).argmax(-1) == y).float().mean(-1)
        tensor([0.9460, 0.9480])
    """
    return _fit_opct_with_info(
        observations, targets, depth=depth, n_trees=n_trees, task=task, seed=seed,
        n_classes=n_classes, feature_names=feature_names, action_names=action_names,
        backend=backend, num_threads=num_threads, kernel_threads=kernel_threads,
        hyperparameters=hyperparameters, warm_start=warm_start,
    )[0]


def _warm_splits(warm_start, depth: int, d_feat: int, n_t: int):
    """``warm_start``'s split weights ``[T, 2**d - 1, D]`` and thresholds (float64), checked against
    the fit (one tree is used for all ``T``), or ``(None, None)``."""
    if warm_start is None:
        return None, None
    if not isinstance(warm_start, ObliqueTree):
        raise TypeError(f"warm_start must be an ObliqueTree or None, got {type(warm_start).__name__}")
    w, t = warm_start.weight.detach().double(), warm_start.threshold.detach().double()
    if w.dim() == 2:
        w, t = w[None], t[None]
    if w.dim() != 3 or w.shape[1:] != (2**depth - 1, d_feat) or w.shape[0] not in (1, n_t):
        raise ValueError(f"warm_start must be 1 or {n_t} trees of depth {depth} on {d_feat} features "
                         f"(weight [T, {2**depth - 1}, {d_feat}]), got weight {tuple(warm_start.weight.shape)}")
    if not (bool(torch.isfinite(w).all()) and bool(torch.isfinite(t).all())):
        raise ValueError("warm_start's splits must be finite")
    return w.expand(n_t, -1, -1), t.expand(n_t, -1)


#: the fewest rows (summed over a level's nodes) per kernel thread for ``kernel_threads=None``: a
#: smaller level is not worth a thread hand-off (tens of microseconds)
ROWS_PER_KERNEL_THREAD = 4096


def _kernel_threads_for(kernel_threads: int | None, rows: int) -> int:
    """Threads for one level of ``rows`` rows: the explicit count, or the automatic choice."""
    if kernel_threads is not None:
        return kernel_threads
    return max(1, min(available_cpus(), rows // ROWS_PER_KERNEL_THREAD))


def _fit_opct_with_info(observations, targets, *, num_threads, kernel_threads=None,
                        **kwargs) -> tuple[ObliqueTree, dict]:
    """``fit_opct`` (its arguments by keyword, the hyperparameters as a dict) and an info dict:
    ``n_iter``, the most Adam iterations any node ran (the estimators' ``n_iter_``)."""
    if kernel_threads is not None and (isinstance(kernel_threads, bool) or not isinstance(kernel_threads, int)
                                       or kernel_threads < 1):
        raise ValueError(f"kernel_threads must be an int >= 1 or None (the available CPUs), "
                         f"got {kernel_threads!r}")
    with torch_threads(num_threads):
        return _fit_opct(observations, targets, kernel_threads=kernel_threads, **kwargs)


def _fit_opct(
    observations, targets, *, depth, n_trees, task, seed, n_classes, hyperparameters, kernel_threads,
    feature_names=None, action_names=None, backend="auto", warm_start=None,
) -> tuple[ObliqueTree, dict]:
    hp = _check_hyperparameters(hyperparameters)
    x, y, labels, depth = fit_inputs(observations, targets, depth=depth, task=task, n_classes=n_classes)
    n, d_feat = x.shape
    if task == "classification" and labels is None and bool(((y == 0) | (y == 1)).all() and (y.sum(-1) == 1).all()):
        labels = y.argmax(-1)  # exactly one-hot: same fast path as class indices
    k_out = y.shape[1]
    seeds = tree_seeds(seed, n_trees)
    n_t = len(seeds)
    warm_w, warm_t = _warm_splits(warm_start, depth, d_feat, n_t)
    warm = warm_w is not None
    eps, max_rel = hp["eps"], 1.0 - hp["min_impurity_decrease"]
    dev, dt = x.device, x.dtype
    use_c = _use_c_kernel(backend, x, d_feat + 1, k_out)
    if task == "classification" and labels is not None and int(labels.unique().numel()) == 1:
        log.warning("fit_opct: the targets hold a single class; every tree is a single leaf")

    rngs = [np.random.Generator(np.random.PCG64(s)) for s in seeds]  # see seeds.standard_normal
    n_nodes = 2**depth - 1
    weight = torch.zeros(n_t, n_nodes, d_feat, dtype=dt, device=dev)
    threshold = torch.zeros(n_t, n_nodes, dtype=dt, device=dev)
    yd = y.double()

    # every (tree, sample) pair m = tree * N + sample, kept sorted by its node ("segment")
    # within the level, and stable (by m) within a node
    order = torch.arange(n_t * n, device=dev)
    counts = torch.full((n_t,), n, dtype=torch.long, device=dev)
    active = torch.ones(n_t, dtype=torch.bool, device=dev)  # per node of the level: may still split
    # per node of the level: mean and population std of its targets (carried from the parent's
    # child statistics; the root's from the data)
    mean0, std0 = _target_stats(torch.zeros(n, dtype=torch.long, device=dev), 1, counts[:1], k_out, labels, yd,
                                torch.arange(n, device=dev))
    node_mean, node_std = mean0.expand(n_t, k_out), std0.expand(n_t, k_out)
    value = node_mean.view(n_t, 1, k_out)  # per node of the level: its mean target
    # the unit of "pure": eps times each target's spread over all samples (frequencies: 1), so that
    # rescaling a target does not change the tree; an exactly constant target keeps unit 1
    unit = torch.ones(k_out, dtype=torch.float64, device=dev) if labels is not None else node_std[0]
    unit = torch.where(unit > 0, unit, 1.0)
    floor = eps * unit
    total_iters = max_iters = 0
    c_rows = use_c and dt == torch.float32 and _C_BOOKKEEPING  # the rows' bookkeeping in C too
    smp_next = None
    for level in range(depth):
        width = 2**level
        n_seg = n_t * width
        # the node of each row (order[i]); the C bookkeeping needs it only in rare branches (so with
        # c_rows, seg and cseg may be None: made where needed)
        seg = None if c_rows else _segments(counts)
        smp = smp_next if smp_next is not None else order.remainder(n) if n_t > 1 else order
        cls = _take(labels, smp) if labels is not None else None
        y_mean, y_std = node_mean, node_std
        impurity = torch.where(y_std < floor, floor, y_std)  # spyct: per-target std, floored at eps
        cand = active & (counts >= hp["min_examples_to_split"]) & (_ordered_sum(impurity / unit) / k_out > 2 * eps)
        draws = torch.from_numpy(eps * standard_normal(rngs, width * (d_feat + 1))).to(dev, dt)
        split = torch.zeros(n_seg, dtype=torch.bool, device=dev)
        right_all = torch.zeros(order.shape, dtype=torch.bool, device=dev)
        nxt = 2 * n_seg
        cnt_next = torch.zeros(nxt, dtype=torch.long, device=dev)
        node_mean = torch.zeros(nxt, k_out, dtype=torch.float64, device=dev)
        node_std = torch.zeros(nxt, k_out, dtype=torch.float64, device=dev)
        if bool(cand.any()):
            cand_ids = cand.nonzero().flatten()
            n_c = cand_ids.numel()
            if n_c == n_seg:  # every node may split (typical): every sample takes part
                pos, cseg, smp_c = None, seg, smp
            else:
                seg = _segments(counts) if seg is None else seg
                pos = _take(cand, seg).nonzero().flatten()  # candidate samples, still sorted by node
                remap = torch.full((n_seg,), -1, dtype=torch.long, device=dev)
                remap[cand_ids] = torch.arange(n_c, device=dev)
                cseg = _take(remap, _take(seg, pos))
                smp_c = _take(smp, pos)
            ccount = counts[cand_ids]
            xr = None if c_rows else _take(x, smp_c)  # the C path reads x's rows through smp_c
            cls_c = None if labels is None else (cls if pos is None else _take(cls, pos))
            ys_std = torch.where(y_std[cand_ids] < floor, unit, y_std[cand_ids]).to(dt)
            ys_mean = y_mean[cand_ids].to(dt)
            # spyct's init: tiny random weights, bias = -median projection, L2-normalised
            wb = draws.reshape(n_seg, d_feat + 1)[cand_ids].clone()
            wb[:, -1] = 0.0
            if warm:  # a warm start where the same node of the same tree splits there: [w, -t]
                heap = width - 1 + cand_ids % width
                ww, wt = warm_w[cand_ids // width, heap].to(dt), warm_t[cand_ids // width, heap].to(dt)
                started = (ww != 0).any(-1)
                wb[:, -1] = float("nan")  # the kernel's mark of a row that starts as spyct's
                wb[started] = torch.cat([ww, -wt[:, None]], 1)[started]
            # the rows each node learns its split on: all, or a subsample of a large node's
            lseg, lcount, lsmp, lcls = cseg, ccount, smp_c, cls_c
            limit = hp["split_subsample"]
            if limit and int(ccount.max()) > limit:
                cseg = _segments(ccount) if cseg is None else cseg
                node_seeds = [[seeds[c // width], level, c % width] for c in cand_ids.tolist()]
                rows = _split_rows(ccount, limit, node_seeds)
                lseg, lsmp = _take(cseg, rows), _take(smp_c, rows)
                lcls = _take(cls_c, rows) if labels is not None else None
                lcount = ccount.clamp(max=limit)
                # a subsampled node standardises its targets with the subsample's statistics
                sub_mean, sub_std = _target_stats(lseg, n_c, lcount, k_out, lcls, yd, lsmp)
                big = (ccount > limit)[:, None]
                ys_mean = torch.where(big, sub_mean.to(dt), ys_mean)
                ys_std = torch.where(big, torch.where(sub_std < floor, unit, sub_std).to(dt), ys_std)
            if use_c:
                rows = lsmp if c_rows else None  # with rows, the kernel reads x's and y's rows itself
                tgt = dict(labels=lcls) if labels is not None else dict(ys=y if c_rows else _take(y, lsmp))
                wb, iters, x_mean, x_std = _kernel.optimise(
                    x if c_rows else _take(x, lsmp), lcount, wb, hp, mean=ys_mean, std=ys_std, rows=rows,
                    n_threads=_kernel_threads_for(kernel_threads, lsmp.shape[0]), warm=warm, **tgt)
            else:
                wb, iters, x_mean, x_std = _torch_node_splits(
                    _take(x, lsmp), lseg, lcount, wb, hp, ys_mean, ys_std, _take(y, lsmp) if labels is None else None,
                    lcls, warm=warm)
            total_iters += int(iters.sum())
            max_iters = max(max_iters, int(iters.max()))
            # weights below 2 eps -> 0, L1-normalise, undo the standardisation
            wb = torch.where(wb.abs() < 2 * eps, 0.0, wb / (_ordered_sum(wb[:, :-1].abs())[:, None] + eps))
            w_raw = (wb[:, :-1].double() / x_std).to(dt)
            t_raw = (_ordered_dot(w_raw.double(), x_mean) - wb[:, -1].double()).to(dt)
            # hard split with the ObliqueTree rule, right iff w·x > t (its batched routing may round
            # differently for a sample within float32 rounding of the hyperplane)
            if c_rows:
                right = _kernel.route(x, ccount, w_raw, t_raw, rows=smp_c)
                ch_count, ch_mean, ch_std = _kernel.child_stats(
                    ccount, right, k=k_out, **(dict(labels=cls_c) if labels is not None else dict(y=yd, smp=smp_c)))
            else:
                right = _ordered_dot(xr, _take(w_raw, cseg)) > _take(t_raw, cseg)
                child = cseg * 2 + right.long()
                ch_count = torch.bincount(child, minlength=2 * n_c)
                ch_mean, ch_std = _target_stats(child, 2 * n_c, ch_count, k_out, cls_c, yd, smp_c)
            ch_imp = torch.where(ch_std < floor, floor, ch_std).view(-1, 2, k_out)
            rel = _ordered_sum(ch_imp / impurity[cand_ids][:, None, :]) / k_out  # [Gc, 2]
            ok = (ch_count.view(-1, 2) > 0).all(-1) & (rel < max_rel).any(-1)
            split[cand_ids[ok]] = True
            acc_t, acc_node = cand_ids[ok] // width, cand_ids[ok] % width
            weight[acc_t, width - 1 + acc_node] = w_raw[ok]
            threshold[acc_t, width - 1 + acc_node] = t_raw[ok]
            if bool(ok.all()):
                right_ok = right
            else:
                cseg = _segments(ccount) if cseg is None else cseg
                right_ok = right & _take(ok, cseg)
            if pos is None:
                right_all = right_ok
            else:
                right_all.index_copy_(0, pos, right_ok)
            # the accepted nodes' children: counts and target statistics for the next level
            ok2 = ok.repeat_interleave(2)
            kids = (2 * cand_ids[:, None] + torch.arange(2, device=dev)).flatten()[ok2]
            cnt_next[kids] = ch_count[ok2]
            node_mean[kids] = ch_mean[ok2]
            node_std[kids] = ch_std[ok2]
        # next level: children of split nodes may split; everything else passes through (left).
        # Samples of nodes that did not split leave the working set: their subtree's leaves
        # inherit the node's value (all its samples would reach its leftmost leaf anyway).
        inherited = value.repeat_interleave(2, dim=1).reshape(nxt, k_out)
        value = torch.where((cnt_next > 0)[:, None], node_mean, inherited).view(n_t, 2 * width, k_out)
        if level + 1 < depth:
            if not bool(split.any()):
                value = value.repeat_interleave(2 ** (depth - level - 1), dim=1)
                break
            if bool(split.all()):  # every node split: every sample goes on
                kept = order, counts, right_all
            else:
                seg = _segments(counts) if seg is None else seg
                keep = _take(split, seg).nonzero().flatten()
                kept = _take(order, keep), counts * split, _take(right_all, keep)
            if c_rows:
                order, smp_next = _kernel.partition(*kept, cnt_next, n)
            else:
                order = _stable_partition(*kept, cnt_next)
        counts = cnt_next
        active = split.repeat_interleave(2)
    log.debug("fit_opct: %d trees, depth %d, %d Adam iterations in total", n_t, depth, total_iters)
    tree = ObliqueTree(weight, threshold, value.to(dt), kind=task, feature_names=feature_names,
                       action_names=action_names)
    return tree, {"n_iter": max_iters}

