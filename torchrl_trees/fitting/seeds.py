"""Per-tree seeds: how an integer seed becomes one seed per tree of an ensemble."""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

__all__ = ["tree_seeds"]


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
