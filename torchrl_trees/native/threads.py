"""Scoped torch intra-op thread count, and the CPUs a process may use."""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import os
from collections.abc import Iterator

import torch

__all__ = ["THREADS_VARIABLE", "available_cpus", "thread_pool", "torch_threads"]


#: caps the threads of the compiled kernels (OPCT fit, fused rollout) and EnvPool, e.g. to 1 when a
#: local sweep runs one job per core; the results do not depend on it
THREADS_VARIABLE = "TORCHRL_TREES_THREADS"


def available_cpus() -> int:
    """The threads the library's own parallel work may use: the CPUs this process may run on (its
    affinity mask where the OS has one, else the CPU count), at most ``$TORCHRL_TREES_THREADS``.

    >>> available_cpus() >= 1
    True
    """
    try:
        cpus = max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity API (macOS, Windows)
        cpus = max(1, os.cpu_count() or 1)
    cap = os.environ.get(THREADS_VARIABLE, "").strip()
    if not cap:
        return cpus
    if not cap.isdigit() or int(cap) < 1:
        raise ValueError(f"{THREADS_VARIABLE}={cap!r}: set it to a whole number of threads >= 1 "
                         "(or unset it to use every CPU this process may run on)")
    return min(cpus, int(cap))


@contextlib.contextmanager
def torch_threads(num_threads: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(num_threads)``, restoring the count afterwards.

    ``None`` leaves the count alone. The library's hot paths (tree fitting, batched rollouts) are many
    small tensor ops, for which one thread is fastest: on a 2-core CPU under load a batched evaluation took 3.9 s
    with 2 threads and 0.17 s with 1.

    >>> with torch_threads(1):
    ...     torch.get_num_threads()
    1
    """
    if num_threads is not None and (isinstance(num_threads, bool) or not isinstance(num_threads, int)
                                    or num_threads < 1):
        raise ValueError(f"num_threads must be an int >= 1 or None, got {num_threads!r}")
    before = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def thread_pool(n_threads: int, name: str) -> concurrent.futures.ThreadPoolExecutor:
    """A pool of ``n_threads`` threads named ``name``, kept for this process (the compiled kernels
    release the GIL). Keyed by pid: a forked child, whose copy of the parent's pool has no threads,
    gets its own."""
    return _process_pool(n_threads, name, os.getpid())


@functools.cache
def _process_pool(n_threads: int, name: str, pid: int) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(n_threads, thread_name_prefix=name)
