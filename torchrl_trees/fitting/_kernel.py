"""The optional compiled OPCT node optimiser (``_opct_kernel.c``), loaded with ``ctypes``.

It is compiled on first use with the system C compiler by :mod:`torchrl_trees.native.build` (the
cache, its checks and environment variables); ``python -m torchrl_trees.fitting`` builds
and self-checks it ahead of time (for example on a login node, for compute nodes without a
compiler). Without it ``fit_opct`` warns once and uses its pure-torch path (same algorithm, ~10x
slower on CPU).

Why compile at first use, and not an extension built at install time or numba: the package stays
one pure-Python wheel (no per-platform wheels to build, an editable install needs no build step),
and a user without a compiler still gets a working package, just slower. A build-time extension
would need either platform wheels for every OS, architecture and Python or a compiler at install
time anyway; numba would add a heavy dependency (llvmlite, pinned to numpy and Python versions)
and JIT-compile again in every process unless its own cache works. One small C file compiled once
per (source, compiler, architecture) costs about a second, once.

Reproducibility: the flags (:data:`~torchrl_trees.native.build.FLAGS`) keep IEEE semantics (no ``-ffast-math``, no
``-march=native``, ``-ffp-contract=off``: no fused multiply-add, which some CPUs have and others
not), the kernel calls no libm transcendental and fixes every summation order, runs without
OpenMP, and sets the default floating-point environment for each call; so the kernel computes
bit-identical floats on every CPU (SSE2, AVX2 and AVX-512 builds are compared in the tests), and
with the grower's own care (see ``opct.py``) so is a whole ``backend="c"`` tree.
``n_threads > 1`` splits the nodes of a level between threads (each node is computed the same
way wherever it runs), which ctypes allows by releasing the GIL.
"""

from __future__ import annotations

import bisect
import ctypes
import functools
import itertools
import os
import platform
import warnings
from pathlib import Path

import torch

from torchrl_trees.native import build as _native
from torchrl_trees.native.threads import thread_pool

__all__ = ["SOURCE", "load", "optimise"]

MAX_WIDTH = 64  # D + 1 and K must fit the kernel's stack arrays
ABI_VERSION = 6  # opct_abi_version() of the source this module drives
_ERRORS = {1: "out of memory", 2: "invalid arguments"}


def _declare(lib: ctypes.CDLL) -> None:
    p, i64, dbl = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    lib.opct_optimise.argtypes = [p] * 10 + [i64] * 4 + [dbl] * 6 + [ctypes.c_int, dbl, dbl, p]
    lib.opct_optimise.restype = ctypes.c_int
    lib.opct_sigmoid.argtypes = [p, p, i64]
    lib.opct_sigmoid.restype = None
    lib.opct_route.argtypes = [p, p, p, p, p, i64, i64, p]
    lib.opct_route.restype = None
    lib.opct_child_stats.argtypes = [p, i64, p, p, p, p, i64, p, p, p]
    lib.opct_child_stats.restype = None
    lib.opct_partition.argtypes = [p, p, p, i64, p, i64, p, p]
    lib.opct_partition.restype = None
    lib.opct_isa.restype = ctypes.c_int
    lib.opct_debug_live_allocations.restype = i64
    lib.opct_debug_fail_allocations_after.argtypes = [i64]


ISA_FLAGS = {"auto": (), "sse2": ("-DOPCT_NO_CLONES",), "avx2": ("-DOPCT_NO_CLONES", "-mavx2"),
             "avx512": ("-DOPCT_NO_CLONES", "-mavx512f")}
"""``TORCHRL_TREES_KERNEL_ISA``: ``auto`` (default) builds the node loop for AVX-512, AVX2 and SSE2
and runs the best the CPU has; the others build only that one variant, so that one CPU can run
what another would (``tests/test_cpu_independence.py``). Every variant computes the same floats."""
_ISA_CODES = {0: "auto", 1: "sse2", 2: "avx2", 512: "avx512"}


def isa_flags() -> tuple[str, ...]:
    """The extra build flags ``TORCHRL_TREES_KERNEL_ISA`` asks for (refusing what this CPU cannot run)."""
    isa = os.environ.get("TORCHRL_TREES_KERNEL_ISA", "auto").strip().lower() or "auto"
    if isa not in ISA_FLAGS:
        raise ValueError(f"TORCHRL_TREES_KERNEL_ISA={isa!r}; valid values are {', '.join(ISA_FLAGS)}")
    if isa in ("avx2", "avx512"):
        cpuinfo = Path("/proc/cpuinfo")
        flags = set(cpuinfo.read_text().split()) if cpuinfo.exists() else set()
        needed = {"avx2": "avx2", "avx512": "avx512f"}[isa]
        if platform.machine() not in ("x86_64", "AMD64") or needed not in flags:
            raise ValueError(f"TORCHRL_TREES_KERNEL_ISA={isa}: this CPU cannot run {isa} code "
                             f"(no {needed!r} in /proc/cpuinfo); unset it or use sse2"
                             + (" or avx2" if "avx2" in flags else ""))
    return ISA_FLAGS[isa]


SOURCE = _native.Source(Path(__file__).with_name("_opct_kernel.c"), "opct_kernel",
                        "opct_abi_version", ABI_VERSION, _declare, isa_flags)


def isa() -> str:
    """Which node-loop variant the loaded kernel runs: ``"auto"`` (the clones) or the one it was
    built for (``"sse2"``, ``"avx2"``, ``"avx512"``); see :data:`ISA_FLAGS`."""
    return _ISA_CODES[int(_required().opct_isa())]


@functools.cache
def _loaded() -> tuple[_native.Kernel | None, str | None]:
    try:
        return _native.build(SOURCE), None
    except _native.KernelUnavailable as err:
        warnings.warn(f"fit_opct uses its pure-torch path (~10x slower): the compiled OPCT kernel is "
                      f"unavailable ({err}). To fix it, {_native.FIX}.", RuntimeWarning, stacklevel=4)
        return None, str(err)


def load() -> ctypes.CDLL | None:
    """The compiled kernel, building it if needed; ``None`` (warned once per process) if impossible."""
    kernel = _loaded()[0]
    return None if kernel is None else kernel.lib


def _required(lib: ctypes.CDLL | None = None) -> ctypes.CDLL:
    """``lib``, else the loaded kernel; :class:`KernelUnavailable` (with the reason) without one."""
    lib = lib or load()
    if lib is None:
        raise _native.KernelUnavailable(unavailable_reason())
    return lib


def unavailable_reason() -> str | None:
    """Why :func:`load` returned None (None when the kernel is loaded)."""
    return _loaded()[1]


def _chunks(offsets: list[int], n_chunks: int) -> list[tuple[int, int]]:
    """Contiguous node ranges ``[g0, g1)`` of about equal sample counts."""
    n_seg, total = len(offsets) - 1, offsets[-1]
    bounds = [0]
    for c in range(1, n_chunks):  # the first node at or past each share of the samples
        bounds.append(bisect.bisect_left(offsets, total * c / n_chunks, bounds[-1], n_seg))
    bounds.append(n_seg)
    return [(a, b) for a, b in itertools.pairwise(bounds) if b > a]


def optimise(
    x: torch.Tensor,
    counts: torch.Tensor,
    wb: torch.Tensor,
    hp: dict,
    *,
    mean: torch.Tensor,
    std: torch.Tensor,
    ys: torch.Tensor | None = None,
    labels: torch.Tensor | None = None,
    n_threads: int | None = None,
    rows: torch.Tensor | None = None,
    lib: ctypes.CDLL | None = None,
    warm: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Optimise the splits of ``G`` nodes whose samples are contiguous row ranges.

    Args:
        x: raw inputs ``[M, D]`` sorted by node; each node standardises its own. With ``rows``
            (``[M]``, sorted by node), sample ``i`` is row ``rows[i]`` of ``x [N, D]`` and of ``ys``
            (``labels`` stay one per sample): no gathered copy of the inputs.
        counts: samples per node ``[G]``.
        wb: ``[G, D+1]`` initial weights: the raw ``N(0, eps)`` draws; each node sets its bias to
            minus the median projection and L2-normalises (spyct's init). With ``warm``, a row whose
            last entry is not NaN is a warm start instead: the raw hyperplane ``w·x > t`` as
            ``[w, -t]``, mapped into the node's standardised units and L2-normalised.
        mean, std: ``[G, K]`` target standardisation of each node (std already replaced where pure).
        ys: raw targets ``[M, K]`` (dense path), or
        labels: class ids ``[M]`` (one-hot targets).
        n_threads: threads to split the nodes between (default ``torch.get_num_threads()``).
        lib: a library from ``native.build.open_library(SOURCE, path)`` (default :func:`load`'s).

    Returns:
        ``(wb [G, D+1], iterations [G], x_mean [G, D] float64, x_std [G, D] float64)``.
    """
    lib = _required(lib)
    x = x.detach().float().contiguous()
    wb = wb.detach().float().clone().contiguous()
    n_seg, d1 = wb.shape
    k = mean.shape[1]
    offsets = _offsets(counts)
    iters = torch.zeros(n_seg, dtype=torch.int64)
    x_mean = torch.zeros(n_seg, d1 - 1, dtype=torch.float64)
    x_std = torch.ones(n_seg, d1 - 1, dtype=torch.float64)
    mean, std = mean.float().contiguous(), std.float().contiguous()
    if labels is not None:
        labels = labels.to(torch.int64).contiguous()
    else:
        ys = ys.detach().float().contiguous()
    hyper = (int(hp["max_iter"]), float(hp["lr"]), 1.0 / float(hp["C"]), float(hp["tol"]),
             float(hp["eps"]), float(hp["adam_beta1"]), float(hp["adam_beta2"]), 2 if warm else 1,  # init (see wb)
             float(hp.get("score_tol", 0.0)), float(hp.get("direction_tol", 0.0)))
    if rows is not None:
        rows = rows.to(torch.int64).contiguous()
        if rows.numel() != int(offsets[-1]) or (rows.numel() and not (
                0 <= int(rows.min()) and int(rows.max()) < x.shape[0])):
            raise ValueError(f"rows must hold one row of x (of {x.shape[0]}) per sample "
                             f"({int(offsets[-1])}), got {rows.numel()}")
    shared = (x.data_ptr(), ys.data_ptr() if labels is None else None,
              None if labels is None else labels.data_ptr(), None if rows is None else rows.data_ptr())

    def run(g0: int, g1: int) -> int:
        def at(t: torch.Tensor, per_node: int) -> int:  # pointer to node g0's row of t
            return t.data_ptr() + g0 * per_node * t.element_size()

        return lib.opct_optimise(
            shared[0], at(x_mean, d1 - 1), at(x_std, d1 - 1), shared[1], shared[2], at(mean, k),
            at(std, k), at(offsets, 1), at(wb, d1), at(iters, 1), g1 - g0, d1, k, *hyper, shared[3],
        )

    n_threads = torch.get_num_threads() if n_threads is None else n_threads
    if n_threads <= 1 or n_seg <= 1:
        codes = [run(0, n_seg)]
    else:
        chunks = _chunks(offsets.tolist(), min(n_seg, 4 * n_threads))
        codes = list(thread_pool(n_threads, "opct-kernel").map(lambda c: run(*c), chunks))
    code = max(codes)
    if code == 1:
        raise MemoryError(f"the OPCT kernel ran out of memory ({int(counts.max())} samples in a node)")
    if code:
        raise ValueError(f"the OPCT kernel rejected its arguments: {_ERRORS.get(code, code)}")
    return wb, iters, x_mean, x_std


def route(x: torch.Tensor, counts: torch.Tensor, w: torch.Tensor, t: torch.Tensor,
          rows: torch.Tensor | None = None, lib: ctypes.CDLL | None = None) -> torch.Tensor:
    """``right [M]``: ``x_i · w_g > t_g`` for the samples of each node ``g`` (float32, sorted by node).

    Args:
        x: ``float32 [M, D]`` sorted by node, ``counts [G]`` samples each (or, with ``rows [M]``,
            sample ``i`` is row ``rows[i]`` of ``x [N, D]``); ``w float32 [G, D]``,
            ``t float32 [G]``. The same floats as ``opct._ordered_dot(x, w[node]) > t[node]``.
    """
    lib = _required(lib)
    x, w, t = x.float().contiguous(), w.float().contiguous(), t.float().contiguous()
    m = int(counts.sum())
    if rows is not None:
        rows = rows.to(torch.int64).contiguous()
    if x.shape[1] != w.shape[1] or w.shape[0] != counts.numel() or t.shape != (w.shape[0],) \
            or (rows is None and m != x.shape[0]) or (rows is not None and (rows.numel() != m or (
                m and not (0 <= int(rows.min()) and int(rows.max()) < x.shape[0])))):
        raise ValueError(f"route: x {tuple(x.shape)}, w {tuple(w.shape)}, t {tuple(t.shape)}, rows "
                         f"{None if rows is None else tuple(rows.shape)} and counts summing to {m} do not fit")
    right = torch.empty(m, dtype=torch.bool)
    offsets = _offsets(counts)  # held in a name: a temporary's memory is freed before the call
    lib.opct_route(x.data_ptr(), None if rows is None else rows.data_ptr(), offsets.data_ptr(),
                   w.data_ptr(), t.data_ptr(), w.shape[0], w.shape[1], right.data_ptr())
    return right


def _offsets(counts: torch.Tensor) -> torch.Tensor:
    return torch.cat([counts.new_zeros(1), counts.cumsum(0)]).to(torch.int64).contiguous()


def child_stats(counts: torch.Tensor, right: torch.Tensor, *, k: int, y: torch.Tensor | None = None,
                smp: torch.Tensor | None = None, labels: torch.Tensor | None = None,
                lib: ctypes.CDLL | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rows and target statistics of each child ``2 g + right`` of ``G`` nodes (rows sorted by node).

    Args:
        counts: rows per node ``[G]``; ``right bool [M]``; ``k``: targets (or classes).
        y, smp: targets ``float64 [N, k]`` and the sample of each row ``[M]`` (regression), or
        labels: the class of each row ``int64 [M]``.

    Returns:
        ``(count int64 [2G], mean float64 [2G, k], std float64 [2G, k])``: mean and population std
        (or class frequencies ``f`` and ``sqrt(f (1 - f))``), the same floats as
        ``opct._target_stats``.
    """
    lib = _required(lib)
    g = counts.numel()
    count = torch.empty(2 * g, dtype=torch.int64)
    mean = torch.empty(2 * g, k, dtype=torch.float64)
    std = torch.empty(2 * g, k, dtype=torch.float64)
    y = None if y is None else y.double().contiguous()
    smp = None if smp is None else smp.to(torch.int64).contiguous()
    labels = None if labels is None else labels.to(torch.int64).contiguous()
    right = right.to(torch.bool).contiguous()
    if int(counts.sum()) != right.numel() or (labels is None) == (y is None or smp is None) \
            or (labels is not None and labels.numel() != right.numel()) \
            or (smp is not None and (smp.numel() != right.numel() or y.shape[1] != k)):
        raise ValueError("child_stats: give y and smp (regression) or labels (classes), one per row "
                         f"of counts (summing to {int(counts.sum())}), right {tuple(right.shape)}")
    offsets = _offsets(counts)
    lib.opct_child_stats(None if y is None else y.data_ptr(), k, None if smp is None else smp.data_ptr(),
                         None if labels is None else labels.data_ptr(), offsets.data_ptr(),
                         right.data_ptr(), g, count.data_ptr(), mean.data_ptr(), std.data_ptr())
    return count, mean, std


def partition(order: torch.Tensor, counts: torch.Tensor, right: torch.Tensor, counts_next: torch.Tensor,
              n: int, lib: ctypes.CDLL | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``opct._stable_partition(order, counts, right, counts_next)`` and that order modulo ``n``."""
    lib = _required(lib)
    order, right = order.to(torch.int64).contiguous(), right.to(torch.bool).contiguous()
    if not (int(counts.sum()) == order.numel() == right.numel() == int(counts_next.sum())
            and counts_next.numel() == 2 * counts.numel()):
        raise ValueError(f"partition: {order.numel()} rows, counts summing to {int(counts.sum())}, "
                         f"{right.numel()} flags and children counts summing to {int(counts_next.sum())} "
                         "must agree")
    out = torch.empty_like(order)
    out_mod = torch.empty_like(order)
    offsets, next_offsets = _offsets(counts), _offsets(counts_next)
    lib.opct_partition(order.data_ptr(), offsets.data_ptr(), right.data_ptr(), counts.numel(),
                       next_offsets.data_ptr(), n, out.data_ptr(), out_mod.data_ptr())
    return out, out_mod
