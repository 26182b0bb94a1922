"""Reading a sweep: every ``summary.json`` under a directory, checked, as :class:`Run` records.

The run directories are :func:`~torchrl_trees.rundir.find_runs`'s: a complete run has its
``summary.json``; an incomplete one (``.hydra/`` but no summary, an empty leaf) is counted and
ignored. A summary that is not JSON or lacks a field the report needs is a problem: listed, skipped.

A summary may come from anywhere (a shared sweep, a downloaded archive), so it is read as untrusted
input (:meth:`~torchrl_trees.rundir.RunDir.read_summary`: bounded), names matching
:data:`NAME_PATTERN`, integers in the ranges of :data:`LIMITS`. A summary outside them is a problem
like any other (skipped with a warning naming the file, the field and the limit), never a crash.
Nothing a summary names (an oracle checkpoint, a path) is opened.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl_trees.rundir import RunDir, find_runs
from torchrl_trees.rundir import shown as _show

__all__ = ["LIMITS", "NAME_PATTERN", "REFINED", "Run", "Sweep", "load_sweep", "method_name",
           "parse_summary"]

logger = logging.getLogger(__name__)

_TIMES = ("fitting", "evaluation", "labelling", "total")
_HISTORY_TIMES = ("fit_time", "eval_time", "label_time")

NAME_PATTERN = r"[A-Za-z0-9_.:/-]{1,100}"
"""What an env name (``env``) must match: a registry name or a gymnasium id such as ``ALE/Pong-v5``."""
_METHOD_PATTERN = r"[A-Za-z0-9_-]{1,40}"  # sampler and tree names: iter, eps, bb; opct, cart
_ALGORITHM_PATTERN = r"[A-Za-z0-9_.+-]{1,40}"  # config.oracle.algorithm: ppo, td3, sb3, sb3-ppo

LIMITS = {"depth": (1, 12), "seed": (-(2**63), 2**63 - 1), "n_parameters": (0, 10**12),
          "oracle_parameters": (0, 10**12), "history": (0, 100_000)}
"""The inclusive range of each integer field (``history``: its number of iterations; ``depth``: the
library's deepest tree, ``distillation.MAX_DEPTH``)."""
MAX_ABS_RETURN = 1e12
"""Returns and thresholds beyond this magnitude are refused (a plot of 1e308 overflows)."""


REFINED = "+r"
"""Suffix of the tree part of a refined run's method key: ``("iter", "opct+r")`` is ITER+OPCT+R."""


def method_name(sampler: str, tree: str) -> str:
    """``("iter", "opct")`` -> ``"ITER+OPCT"``, the paper's way of naming a method.

    A refined run's key (:attr:`Run.method_key`) names its refinement too:

    >>> method_name("iter", "opct+r")
    'ITER+OPCT+R'
    """
    return f"{sampler.upper()}+{tree.upper()}"


@dataclass(frozen=True)
class Run:
    """One finished run, as far as the report needs it (read from its ``summary.json``).

    Attributes:
        path: the summary file.
        env, sampler, tree, depth, seed: where the run sits in the grid.
        reward_threshold: the env's solved threshold.
        oracle_return: the oracle's mean test return (``None`` when the run did not measure it).
        test_return: mean return of the final tree on the held-out test episodes.
        selection_return: the return the tree was selected by.
        n_parameters: the tree's parameter count.
        wall_time: seconds spent ``fitting``, ``evaluation``, ``labelling`` and in ``total``.
        iteration_times: per iteration ``(fit, eval, label)`` seconds.
        oracle_parameters: the oracle's parameter count, where the summary records it.
        oracle: the run's oracle config (``algorithm``, ``path``, ...), ``{}`` if absent.
        config: the run's distillation settings (``summary["config"]``).
        refined: whether the run refined its tree for return before the test
            (``config["refine"]`` set, ``experiment=shallowest``): a method of its own.
        fidelity: the tree's agreement with the oracle on its test episodes' states: the summary's
            ``fidelity.accuracy`` (discrete actions) or ``fidelity.r2`` (continuous); ``None`` where
            the summary has none (older runs).
    """

    path: Path
    env: str
    sampler: str
    tree: str
    depth: int
    seed: int
    reward_threshold: float
    oracle_return: float | None
    test_return: float
    selection_return: float
    n_parameters: int
    wall_time: dict[str, float]
    iteration_times: tuple[tuple[float, float, float], ...]
    oracle_parameters: int | None = None
    oracle: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    refined: bool = False
    fidelity: float | None = None

    @property
    def method_key(self) -> tuple[str, str]:
        """``(sampler, tree)``, the tree part ending in ``"+r"`` for a refined run (ITER+OPCT+R)."""
        return (self.sampler, self.tree + REFINED if self.refined else self.tree)

    @property
    def method(self) -> str:
        return method_name(*self.method_key)

    @property
    def key(self) -> tuple[str, str, str, int, int]:
        return (self.env, *self.method_key, self.depth, self.seed)


@dataclass
class Sweep:
    """What :func:`load_sweep` found under a directory.

    Attributes:
        root: the sweep directory.
        runs: the finished runs, one per ``(env, sampler, tree, depth, seed)``.
        incomplete: run directories without a ``summary.json``.
        problems: ``(path, reason)`` for summaries that were skipped (unreadable, fields missing,
            a duplicate of another run's grid point).
    """

    root: Path
    runs: list[Run]
    incomplete: list[Path]
    problems: list[tuple[Path, str]]


def _checked(summary: dict, key: str, ok: Callable[[Any], bool], what: str, optional: bool) -> Any:
    value = summary.get(key)
    if value is None and optional:
        return None
    if not ok(value):
        raise ValueError(f"{key!r} must be {what}, got {_show(value)}")
    return value


def _number(summary: dict, key: str, *, optional: bool = False) -> float | None:
    value = _checked(summary, key, lambda v: isinstance(v, int | float) and not isinstance(v, bool)
                     and abs(v) <= MAX_ABS_RETURN, f"a finite number of magnitude <= {MAX_ABS_RETURN:g}", optional)
    return None if value is None else float(value)


def _integer(summary: dict, key: str, *, optional: bool = False) -> int | None:
    low, high = LIMITS[key]
    return _checked(summary, key, lambda v: isinstance(v, int) and not isinstance(v, bool) and low <= v <= high,
                    f"an integer in {low}..{high}", optional)


def _string(summary: dict, key: str, pattern: str = _METHOD_PATTERN, *, optional: bool = False) -> str | None:
    return _checked(summary, key, lambda v: isinstance(v, str) and bool(re.fullmatch(pattern, v)),
                    f"a name matching {pattern}", optional)


def parse_summary(summary: Any, path: Path) -> Run:
    """A :class:`Run` from a decoded ``summary.json``; ``ValueError`` naming what is wrong."""
    if not isinstance(summary, dict):
        raise ValueError(f"expected a JSON object, got {type(summary).__name__}")
    wall = summary.get("wall_time")
    if not isinstance(wall, dict):
        raise ValueError(f"'wall_time' must be an object with {', '.join(_TIMES)}, got {wall!r}")
    history = summary.get("history")
    if not isinstance(history, list):
        raise ValueError(f"'history' must be a list of iterations, got {type(history).__name__}")
    if len(history) > LIMITS["history"][1]:
        raise ValueError(f"'history' has {len(history):,} iterations, more than the "
                         f"{LIMITS['history'][1]:,} a summary may have")
    iteration_times = []
    for i, item in enumerate(history):
        if not isinstance(item, dict):
            raise ValueError(f"history[{i}] must be an object, got {_show(item)}")
        try:
            iteration_times.append(tuple(_number(item, k) for k in _HISTORY_TIMES))
        except ValueError as err:
            raise ValueError(f"history[{i}]: {err}") from None
    config = summary.get("config") if isinstance(summary.get("config"), dict) else {}
    oracle = config.get("oracle") if isinstance(config.get("oracle"), dict) else {}
    try:
        _string(oracle, "algorithm", _ALGORITHM_PATTERN, optional=True)
    except ValueError as err:
        raise ValueError(f"config.oracle.{err}") from None
    agreement = summary.get("fidelity")
    if agreement is not None and not isinstance(agreement, dict):
        raise ValueError(f"'fidelity' must be an object (accuracy or r2, ...), got {_show(agreement)}")
    try:
        fidelity = None if agreement is None else _number(
            agreement, "accuracy" if "accuracy" in agreement else "r2", optional=True)
    except ValueError as err:
        raise ValueError(f"fidelity.{err}") from None
    return Run(
        path=path,
        env=_string(summary, "env", NAME_PATTERN),
        sampler=_string(summary, "sampler"),
        tree=_string(summary, "tree"),
        depth=_integer(summary, "depth"),
        seed=_integer(summary, "seed"),
        reward_threshold=_number(summary, "reward_threshold"),
        oracle_return=_number(summary, "oracle_return", optional=True),
        test_return=_number(summary, "test_return_mean"),
        selection_return=_number(summary, "selection_return"),
        n_parameters=_integer(summary, "n_parameters"),
        wall_time={k: _number(wall, k) for k in _TIMES},
        iteration_times=tuple(iteration_times),
        oracle_parameters=_integer(summary, "oracle_parameters", optional=True),
        oracle=oracle,
        config=config,
        refined=config.get("refine") is not None,
        fidelity=fidelity,
    )


def load_sweep(root: str | os.PathLike, *, exclude: tuple[str | os.PathLike, ...] = ()) -> Sweep:
    """Read the ``summary.json`` of each run under ``root`` (:func:`~torchrl_trees.rundir.find_runs`).

    Args:
        root: a sweep directory (any tree of run directories) or one run directory.
        exclude: directories to skip (e.g. the report's own output directory inside ``root``).

    Returns:
        a :class:`Sweep`. Two summaries for the same ``(env, sampler, tree, depth, seed)`` keep the
        newer file; the other is listed in ``problems``.

    Example:
        >>> import tempfile
        >>> load_sweep(tempfile.mkdtemp()).runs
        []
    """
    root = Path(root)
    unfinished: list[RunDir] = []
    runs: dict[tuple, Run] = {}
    problems: list[tuple[Path, str]] = []
    for run_dir in find_runs(root, exclude=exclude, unfinished=unfinished):
        path = run_dir.summary_path
        try:
            run = parse_summary(run_dir.read_summary(), path)
        except (OSError, ValueError) as err:  # JSONDecodeError, UntrustedInputError
            problems.append((path, f"{type(err).__name__}: {err}"))
            continue
        old = runs.get(run.key)
        if old is not None:
            newer, older = sorted([old, run], key=lambda r: r.path.stat().st_mtime, reverse=True)
            problems.append((older.path, f"duplicate of {newer.path} (same env, method, depth, "
                                         "seed); the newer one is used"))
            run = newer
        runs[run.key] = run
    incomplete = sorted(run_dir.path for run_dir in unfinished)
    if incomplete:
        logger.warning("%d incomplete run directories (no summary.json) ignored", len(incomplete))
    for path, reason in problems:
        logger.warning("skipped %s: %s", path, reason)
    ordered = sorted(runs.values(), key=lambda r: r.key)
    return Sweep(root=root, runs=ordered, incomplete=incomplete, problems=problems)
