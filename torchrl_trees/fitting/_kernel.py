"""The optional compiled OPCT node optimiser (``_opct_kernel.c``), built on first use with the system
C compiler into a per-user cache and loaded with ``ctypes``. Without a compiler ``fit_opct`` falls
back to its pure-torch path (same algorithm, ~10x slower on CPU).

Environment:
    ``TORCHRL_TREES_CC``: the compiler (default ``$CC`` or ``cc``).
    ``TORCHRL_TREES_CACHE``: where the built library goes (default ``~/.cache/torchrl_trees``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch

log = logging.getLogger(__name__)

_SOURCE = Path(__file__).with_name("_opct_kernel.c")
_FLAGS = ["-O3", "-march=native", "-ffast-math", "-fopenmp", "-fPIC", "-shared", "-std=c11"]
MAX_WIDTH = 64  # D + 1 and K must fit the kernel's stack arrays


def _compiler() -> str | None:
    cc = os.environ.get("TORCHRL_TREES_CC") or os.environ.get("CC") or "cc"
    return shutil.which(cc)


@functools.cache
def load() -> ctypes.CDLL | None:
    """The compiled kernel, building it if needed; ``None`` (logged) when that is impossible."""
    cc = _compiler()
    if cc is None:
        log.info("no C compiler found: fit_opct uses its pure-torch path")
        return None
    src = _SOURCE.read_bytes()
    tag = hashlib.sha256(src + " ".join([cc, *_FLAGS, platform.machine(), platform.node()]).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("TORCHRL_TREES_CACHE", Path.home() / ".cache" / "torchrl_trees"))
    lib_path = cache / f"opct_kernel-{tag}.so"
    if not lib_path.exists():
        try:
            cache.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=cache)
            os.close(fd)
            subprocess.run([cc, *_FLAGS, str(_SOURCE), "-o", tmp, "-lm"], check=True, capture_output=True, timeout=120)
            os.replace(tmp, lib_path)  # atomic: a killed build leaves no half-written library
        except (OSError, subprocess.SubprocessError) as err:
            detail = getattr(err, "stderr", b"") or b""
            log.warning("building the OPCT kernel failed (%s %s); using the torch path", err, detail[-500:])
            return None
    lib = ctypes.CDLL(str(lib_path))
    fn = lib.opct_optimise
    p, i64, dbl = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    fn.argtypes = [p, p, p, p, p, p, p, p, p, p, i64, i64, i64, i64, dbl, dbl, dbl, dbl, dbl, dbl, ctypes.c_int, ctypes.c_int]
    fn.restype = None
    return lib


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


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
    init: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Optimise the splits of ``G`` nodes whose samples are contiguous row ranges.

    Args:
        x: raw inputs ``[M, D]`` sorted by node; each node standardises its own.
        counts: samples per node ``[G]``.
        wb: ``[G, D+1]`` initial weights; with ``init=True`` the raw ``N(0, eps)`` draws, and each
            node sets its bias to minus the median projection and L2-normalises (spyct's init).
        mean, std: ``[G, K]`` target standardisation of each node (std already 1 where ~0).
        ys: raw targets ``[M, K]`` (dense path), or
        labels: class ids ``[M]`` (one-hot targets).

    Returns:
        ``(wb [G, D+1], iterations [G], x_mean [G, D] float64, x_std [G, D] float64)``.
    """
    lib = load()
    assert lib is not None
    x = x.detach().float().contiguous()
    wb = wb.detach().float().clone().contiguous()
    n_seg, d1 = wb.shape
    k = mean.shape[1]
    offsets = torch.cat([counts.new_zeros(1), counts.cumsum(0)]).to(torch.int64).contiguous()
    iters = torch.zeros(n_seg, dtype=torch.int64)
    x_mean = torch.zeros(n_seg, d1 - 1, dtype=torch.float64)
    x_std = torch.ones(n_seg, d1 - 1, dtype=torch.float64)
    mean, std = mean.float().contiguous(), std.float().contiguous()
    if labels is not None:
        labels = labels.to(torch.int64).contiguous()
    else:
        ys = ys.detach().float().contiguous()
    lib.opct_optimise(
        _ptr(x), _ptr(x_mean), _ptr(x_std), _ptr(ys if labels is None else None), _ptr(labels),
        _ptr(mean), _ptr(std), _ptr(offsets), _ptr(wb), _ptr(iters), n_seg, d1, k,
        int(hp["max_iter"]), float(hp["lr"]), 1.0 / float(hp["C"]), float(hp["tol"]),
        float(hp["eps"]), float(hp["adam_beta1"]), float(hp["adam_beta2"]), int(init),
        int(torch.get_num_threads()),
    )
    return wb, iters, x_mean, x_std
