"""Per-tree seeds, and the random numbers drawn from them: the same on every CPU.

An integer seed becomes one seed per tree (:func:`tree_seeds`); each tree's seed starts its own
``numpy.random.PCG64`` stream, from which :func:`standard_normal` draws the initial node weights.
PCG64's uniform doubles are integer arithmetic and one exact scaling, and the normal transform
below uses only IEEE-exact operations (``+ - * /``, ``sqrt``, ``frexp``), never a libm or SIMD
transcendental, whose last bits differ between CPUs and libraries (torch's ``randn`` has AVX2 and
AVX-512 kernels; numpy's ziggurat calls libm's ``exp`` and ``log1p`` on its slow paths).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

__all__ = ["standard_normal", "tree_seeds"]


def tree_seeds(seed: int | Sequence[int], n_trees: int | None = None) -> list[int]:
    """The per-tree seeds ``fit_opct`` uses: one 63-bit integer per tree.

    An integer ``seed`` is expanded deterministically (``numpy.random.SeedSequence((seed, k))`` for
    tree ``k``), so ``fit_opct(..., n_trees=T, seed=s)`` tree ``k`` equals
    ``fit_opct(..., n_trees=1, seed=[tree_seeds(s, T)[k]])``. A sequence is taken as is.

    Example:
        >>> tree_seeds(0, 3) == tree_seeds(0, 5)[:3]
        True
    """
    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        n = 1 if n_trees is None else n_trees
        if not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"n_trees must be an integer >= 1, got {n_trees!r}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        return [
            int(np.random.SeedSequence((int(seed), k)).generate_state(1, np.uint64)[0] >> np.uint64(1))
            for k in range(int(n))
        ]
    if isinstance(seed, Sequence) and not isinstance(seed, str):
        seeds = [int(s) for s in seed]
        if not seeds:
            raise ValueError("seed is an empty sequence; pass an int or one seed per tree")
        if n_trees is not None and len(seeds) != n_trees:
            raise ValueError(f"{len(seeds)} seeds given for n_trees={n_trees}; pass one seed per tree")
        return seeds
    raise TypeError(f"seed must be an int or a sequence of ints (one per tree), got {seed!r}")


_LN2 = 0.6931471805599453
_SQRT_HALF = 0.7071067811865476
#: ln m = 2 atanh(t) = sum_k 2 t^(2k+1) / (2k+1), t = (m-1)/(m+1), |t| <= 0.172: 12 terms reach 1e-20
_ATANH = tuple(2.0 / (2 * k + 1) for k in range(12))


def _log(s: np.ndarray) -> np.ndarray:
    """Natural log of positive finite float64s with + - * / and frexp only (within ~2 ulp)."""
    m, e = np.frexp(s)  # s = m 2**e, m in [0.5, 1)
    low = m < _SQRT_HALF
    m = np.where(low, 2.0 * m, m)  # m in [sqrt(1/2), sqrt(2))
    e = e - low
    t = (m - 1.0) / (m + 1.0)
    t2 = t * t
    p = np.full_like(t, _ATANH[-1])
    for c in _ATANH[-2::-1]:
        p = p * t2 + c
    return t * p + e * _LN2


def standard_normal(rngs: Sequence[np.random.Generator], n: int) -> np.ndarray:
    """``n`` standard normal float64 draws from each generator, ``[len(rngs), n]``: the same bits on
    every machine.

    Marsaglia's polar method on pairs of ``rng.random`` uniforms, with :func:`_log` (IEEE-exact
    steps only, see the module docstring). Row ``k`` depends only on ``rngs[k]`` and ``n`` (the
    generators are transformed together only for speed), and so does how far each stream advances.

    Example:
        >>> a = standard_normal([np.random.Generator(np.random.PCG64(s)) for s in (0, 1)], 4)
        >>> b = standard_normal([np.random.Generator(np.random.PCG64(1))], 4)
        >>> a.shape, bool((a[1] == b[0]).all())
        ((2, 4), True)
    """
    out = np.empty((len(rngs), n))
    have = [0] * len(rngs)
    todo = [k for k in range(len(rngs)) if n > 0]
    while todo:
        # ~pi/4 of the pairs land in the unit disc; a generator that falls short draws again
        uv = [2.0 * rngs[k].random(((n - have[k] + 1) // 2 * 3 // 2 + 4, 2)) - 1.0 for k in todo]
        flat = np.concatenate(uv)
        s = flat[:, 0] * flat[:, 0] + flat[:, 1] * flat[:, 1]
        ok = (s > 0.0) & (s < 1.0)
        s = np.where(ok, s, 0.5)
        z = flat * np.sqrt(-2.0 * _log(s) / s)[:, None]
        start = 0
        for k, part in zip(todo, uv, strict=True):
            stop = start + len(part)
            got = z[start:stop][ok[start:stop]].reshape(-1)[: n - have[k]]
            out[k, have[k] : have[k] + got.size] = got
            have[k] += got.size
            start = stop
        todo = [k for k in todo if have[k] < n]
    return out
