"""Hydra helpers for large sweeps: a grid written as lists, and progress with an ETA.

``conf/grid/paper.yaml`` (what ``experiment=paper_grid`` selects) holds the paper's grid as lists,
``grid.envs``, ``grid.depths``, ``grid.seeds``, ``grid.samplers``, ``grid.trees``, and hands them to
Hydra's basic sweeper through the ``sweep`` resolver (:func:`sweep_values`, registered by
:mod:`torchrl_trees.experiment` with ``config_hash`` and ``safe_name``)::

    hydra:
      sweeper:
        params:
          env: ${sweep:${grid.envs}}      # [mountaincar, pendulum] -> "mountaincar,pendulum"

so ``grid.envs=[mountaincar,pendulum] grid.depths=[1,2,3]`` shrinks the grid from the command line.
The config imports the package by naming :class:`SweepProgress` in ``hydra.callbacks`` (Hydra
instantiates callbacks before the sweeper).

:class:`SweepProgress` logs ``runs done / total`` and an ETA after every job. Each job that ends
appends its run directory to ``<sweep dir>/progress.jobs`` (one short ``O_APPEND`` write, safe from
any process: the joblib launcher's workers, Slurm jobs); the count is this sweep's listed run
directories that hold a ``summary.json``, so a resumed sweep counts its skipped runs and another
sweep's runs in the same directory never count. The sweep's start and size live in
``<sweep dir>/progress.json``, rewritten after each job.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, ListConfig, OmegaConf

from torchrl_trees._io import MiB, atomic_write, loads_json, read_bounded
from torchrl_trees.rundir import RunDir, find_runs

__all__ = ["PROGRESS_FILE", "SweepProgress", "format_duration", "sweep_values"]

logger = logging.getLogger(__name__)

PROGRESS_FILE = "progress.json"
JOBS_FILE = "progress.jobs"  # run directories of the jobs of the current sweep that ended, one per line
PROGRESS_MAX_BYTES = 1 * MiB  # progress.json: a few numbers
JOBS_MAX_BYTES = 64 * MiB  # progress.jobs: one path per job (a 100,000-job sweep of 500-character paths: 50 MB)
_MAX_RUNS = 10**9  # progress.json's "total" and "done" above this are not this library's


def sweep_values(values: Any) -> str:
    """The comma-separated sweep string Hydra's basic sweeper expects, from a list (or one value).

    The OmegaConf resolver ``sweep``: ``${sweep:${grid.depths}}``.

    >>> sweep_values([1, 2, 3])
    '1,2,3'
    >>> sweep_values(["mountaincar"])
    'mountaincar'
    """
    if isinstance(values, ListConfig):
        values = OmegaConf.to_container(values, resolve=True)
    if isinstance(values, str | int | float):
        values = [values]
    if not isinstance(values, Sequence) or isinstance(values, str) or len(values) == 0:
        raise ValueError(
            f"a grid axis must be a non-empty list such as [1,2,3], got {values!r} "
            "(write lists with brackets: grid.depths=[1,2,3])"
        )
    for v in values:
        if not isinstance(v, str | int | float) or isinstance(v, bool) or "," in str(v):
            raise ValueError(f"grid values must be plain names or numbers, got {v!r} in {values!r}")
    return ",".join(str(v) for v in values)


def _append_line(path: Path, line: str) -> None:
    """Append ``line`` with one ``O_APPEND`` write (whole lines even from concurrent processes)."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, (line.replace("\n", " ") + "\n").encode())
    finally:
        os.close(fd)


def _finished_summaries(sweep_dir: Path) -> list[float]:
    """The ``summary.json`` modification times of the run directories listed in ``progress.jobs``."""
    try:
        data = read_bounded(str(sweep_dir / JOBS_FILE), limit=JOBS_MAX_BYTES, what="sweep job list")
    except OSError:
        return []
    except ValueError as err:  # UntrustedInputError: larger than any sweep writes
        logger.warning("not counting the finished runs: %s", err)
        return []
    listed = set(data.decode("utf-8", errors="replace").splitlines())
    times = []
    for run_dir in listed:
        try:
            times.append(RunDir(run_dir).summary_path.stat().st_mtime)
        except OSError:
            continue
    return times


def format_duration(seconds: float | None) -> str:
    """``3725`` -> ``'1:02:05'``; ``None`` or not finite -> ``'?'``.

    >>> format_duration(3725.4)
    '1:02:05'
    """
    if seconds is None or not math.isfinite(seconds):
        return "?"
    seconds = round(max(seconds, 0.0))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _sweep_size(config: DictConfig) -> int | None:
    """The number of jobs Hydra's basic sweeper makes of ``config`` (``None`` for other sweepers)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if not str(config.hydra.sweeper.get("_target_", "")).endswith("BasicSweeper"):
        return None
    params = config.hydra.sweeper.get("params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()]
    arguments += list(OmegaConf.to_container(config.hydra.overrides.task, resolve=False))
    overrides = OverridesParser.create().parse_overrides(arguments)
    return len(BasicSweeper.split_arguments(overrides, None)[0])


class SweepProgress(Callback):
    """Hydra callback: after each job, log ``done/total``, the elapsed time and an ETA.

    Enable it in a config (``conf/grid/paper.yaml`` does)::

        hydra:
          callbacks:
            progress:
              _target_: torchrl_trees.experiment.sweeps.SweepProgress

    ``on_multirun_start`` (the launching process) sizes the sweep and starts the two files (see the
    module), ``on_job_end`` (wherever the job ran) logs the progress line. The ETA extrapolates the
    rate of runs finished since the start (the skipped runs of a resumed sweep do not count).

    Args:
        total: the number of runs, where the sweeper is not Hydra's basic one (optional).
    """

    def __init__(self, total: int | None = None) -> None:
        self.total = total

    # -- in the launching process ---------------------------------------------------------------
    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        total = self.total if self.total is not None else _sweep_size(config)
        state = {"total": total, "started": time.time()}
        self._write(sweep_dir, state)
        atomic_write(sweep_dir / JOBS_FILE, lambda f: None, binary=False)  # this sweep's jobs, none yet
        here = sum(run.complete for run in find_runs(sweep_dir))
        logger.info(
            "sweep of %s runs into %s (%d finished runs already there)", "?" if total is None else total,
            sweep_dir, here,
        )

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        line = self.update(Path(config.hydra.sweep.dir))
        logger.info("sweep finished: %s", line)

    # -- wherever the job ran -------------------------------------------------------------------
    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        try:
            sweep_dir = Path(config.hydra.sweep.dir)
        except Exception:  # a single run (no sweep): nothing to report
            return
        run_dir = config.hydra.runtime.get("output_dir")
        if run_dir:
            _append_line(sweep_dir / JOBS_FILE, str(run_dir))
        logger.info("sweep progress: %s", self.update(sweep_dir))

    def update(self, sweep_dir: Path) -> str:
        """Count this sweep's finished runs, rewrite ``progress.json``, return the line."""
        state = self._read(sweep_dir)
        total = state.get("total", self.total)
        started = state.get("started")
        finished = _finished_summaries(sweep_dir)
        done = len(finished)
        elapsed = None if started is None else time.time() - started
        new = sum(1 for mtime in finished if started is None or mtime >= started)
        eta = None
        if total is not None and elapsed is not None and new > 0:
            eta = max(total - done, 0) * elapsed / new
        state.update(total=total, done=done, elapsed_s=elapsed, eta_s=eta, updated=time.time())
        self._write(sweep_dir, state)
        share = "" if not total else f" ({100 * done / total:.1f}%)"
        return (
            f"{done}/{'?' if total is None else total} runs done{share}, "
            f"elapsed {format_duration(elapsed)}, ETA {format_duration(eta)}"
        )

    @staticmethod
    def _read(sweep_dir: Path) -> dict[str, Any]:
        """``progress.json``'s ``total`` and ``started``, where present and sane (else left out)."""
        path = sweep_dir / PROGRESS_FILE
        try:
            state = loads_json(read_bounded(str(path), limit=PROGRESS_MAX_BYTES, what="sweep progress file"),
                               source=str(path), what="sweep progress file")
        except OSError:
            return {}
        except ValueError as err:  # not JSON, too large, too deep: start the progress afresh
            logger.warning("ignoring %s: %s", path, err)
            return {}
        if not isinstance(state, dict):
            logger.warning("ignoring %s: it holds a JSON %s, not an object", path, type(state).__name__)
            return {}
        kept: dict[str, Any] = {}
        total, started = state.get("total"), state.get("started")
        if total is None or (isinstance(total, int) and not isinstance(total, bool) and 0 <= total <= _MAX_RUNS):
            kept["total"] = total
        else:
            logger.warning("ignoring %s: 'total' must be null or an integer in 0..%d", path, _MAX_RUNS)
        if isinstance(started, int | float) and not isinstance(started, bool) and math.isfinite(started):
            kept["started"] = float(started)
        elif started is not None:
            logger.warning("ignoring %s: 'started' must be a finite number (seconds since the epoch)", path)
        return kept

    @staticmethod
    def _write(sweep_dir: Path, state: dict[str, Any]) -> None:
        text = json.dumps(state, indent=2) + "\n"
        atomic_write(sweep_dir / PROGRESS_FILE, lambda f: f.write(text), binary=False)
