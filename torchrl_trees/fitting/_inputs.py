"""Input checks shared by the fitters: every bad input fails here, early, with a clear message."""

from __future__ import annotations

import numbers

import torch

TASKS = ("classification", "regression")


def fit_inputs(observations, targets, *, depth, task: str, n_classes: int | None):
    """The fitters' checked inputs: ``(x [N, D], y [N, K], labels [N] or None, depth)`` (see
    :func:`as_observations`, :func:`as_targets`); ``N >= 2`` and ``1 <= depth <= 24``."""
    x = as_observations(observations)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 samples to fit a tree, got N = {n}")
    if isinstance(depth, bool) or not isinstance(depth, numbers.Integral) or depth < 1:
        raise ValueError(f"depth must be an integer >= 1, got {depth!r}")
    if depth > 24:
        raise ValueError(f"depth={depth} is too deep for a complete tree stored as tensors (max 24)")
    return x, *as_targets(targets, n, task=task, n_classes=n_classes), int(depth)


def as_observations(observations) -> torch.Tensor:
    """``observations`` (tensor or array-like ``[N, D]``) as a finite floating tensor ``[N, D]``."""
    x = torch.as_tensor(observations)
    if x.ndim != 2:
        raise ValueError(
            f"observations must be a 2-D array [N, D], got shape {tuple(x.shape)}; "
            "reshape a single feature with x[:, None] or flatten extra batch dims with x.reshape(-1, D)"
        )
    if x.is_complex() or x.dtype == torch.bool:
        raise ValueError(f"observations must be real numbers, got dtype {x.dtype}")
    x = x.to(torch.float32)
    if x.shape[1] < 1:
        raise ValueError("observations have no features (D = 0)")
    _check_finite_rows(x, "observations", "drop or impute those rows before fitting")
    return x


def _check_finite_rows(values: torch.Tensor, what: str, fix: str) -> None:
    if not torch.isfinite(values).all():
        bad = (~torch.isfinite(values)).any(-1).nonzero().flatten()
        raise ValueError(f"{what} contain NaN or inf in {bad.numel()} row(s) (first: {bad[:5].tolist()}); {fix}")


def as_targets(targets, n_samples: int, *, task: str,
               n_classes: int | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Targets as ``(values [N, K] float32, labels [N] int64 or None)``.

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
        values = torch.nn.functional.one_hot(labels, int(n_classes)).to(torch.float32)
        return values, labels
    values = y.to(torch.float32)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[1] < 1:
        raise ValueError("targets have no columns (K = 0)")
    _check_finite_rows(values, "targets", "drop those samples before fitting")
    if task == "classification" and n_classes is not None and values.shape[1] != n_classes:
        raise ValueError(f"targets have K = {values.shape[1]} columns but n_classes={n_classes}")
    return values, labels
