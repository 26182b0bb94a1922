"""Input checks shared by the fitters: every bad input fails here, early, with a clear message."""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np
import torch

TASKS = ("classification", "regression")


def as_observations(observations, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``observations`` (tensor or array-like ``[N, D]``) as a finite floating tensor ``[N, D]``."""
    x = torch.as_tensor(observations)
    if x.ndim != 2:
        raise ValueError(
            f"observations must be a 2-D array [N, D], got shape {tuple(x.shape)}; "
            "reshape a single feature with x[:, None] or flatten extra batch dims with x.reshape(-1, D)"
        )
    if x.is_complex() or x.dtype == torch.bool:
        raise ValueError(f"observations must be real numbers, got dtype {x.dtype}")
    x = x.to(dtype)
    if x.shape[1] < 1:
        raise ValueError("observations have no features (D = 0)")
    if not torch.isfinite(x).all():
        bad = (~torch.isfinite(x)).any(-1).nonzero().flatten()
        raise ValueError(
            f"observations contain NaN or inf in {bad.numel()} row(s) (first: {bad[:5].tolist()}); "
            "drop or impute those rows before fitting"
        )
    return x


def as_targets(
    targets, n_samples: int, *, task: str, n_classes: int | None, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Targets as ``(values [N, K] float, labels [N] int64 or None)``.

    Classification accepts class indices ``[N]`` (integers ``0 .. n_classes-1``; one-hot encoded with
    ``K = n_classes``, default ``max + 1``) or scores / one-hot / probabilities ``[N, K]``.
    Regression accepts ``[N]`` (``K = 1``) or ``[N, K]``.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    y = torch.as_tensor(targets)
    if y.ndim not in (1, 2) or y.shape[0] != n_samples:
        raise ValueError(
            f"targets must have shape [N] or [N, K] with N = {n_samples} (the number of observations), "
            f"got {tuple(y.shape)}"
        )
    if y.is_complex():
        raise ValueError(f"targets must be real numbers, got dtype {y.dtype}")
    labels = None
    if task == "classification" and y.ndim == 1:
        if y.is_floating_point():
            if not torch.isfinite(y).all():
                raise ValueError("classification targets contain NaN or inf")
            if (y != y.round()).any():
                raise ValueError(
                    "classification targets [N] must be integer class indices; got non-integral floats "
                    "(pass one-hot / probabilities as [N, K], or use task='regression')"
                )
        labels = y.to(torch.int64)
        if labels.min() < 0:
            raise ValueError(f"class indices must be >= 0, got min {int(labels.min())}")
        k = int(labels.max()) + 1
        if n_classes is None:
            n_classes = k
        elif not isinstance(n_classes, numbers.Integral) or n_classes < k:
            raise ValueError(
                f"n_classes={n_classes!r} but the targets contain class index {k - 1}; "
                "pass n_classes >= max(targets) + 1"
            )
        values = torch.nn.functional.one_hot(labels, int(n_classes)).to(dtype)
        return values, labels
    if y.dtype == torch.bool:
        y = y.to(dtype)
    values = y.to(dtype)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[1] < 1:
        raise ValueError("targets have no columns (K = 0)")
    if not torch.isfinite(values).all():
        bad = (~torch.isfinite(values)).any(-1).nonzero().flatten()
        raise ValueError(
            f"targets contain NaN or inf in {bad.numel()} row(s) (first: {bad[:5].tolist()}); "
            "drop those samples before fitting"
        )
    if task == "classification" and n_classes is not None and values.shape[1] != n_classes:
        raise ValueError(f"targets have K = {values.shape[1]} columns but n_classes={n_classes}")
    return values, labels


def check_common(n_samples: int, depth) -> int:
    """Validate ``N >= 2`` and ``depth >= 1``; return ``depth`` as int."""
    if n_samples < 2:
        raise ValueError(f"need at least 2 samples to fit a tree, got N = {n_samples}")
    if isinstance(depth, bool) or not isinstance(depth, numbers.Integral) or depth < 1:
        raise ValueError(f"depth must be an integer >= 1, got {depth!r}")
    if depth > 24:
        raise ValueError(f"depth={depth} is too deep for a complete tree stored as tensors (max 24)")
    return int(depth)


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
