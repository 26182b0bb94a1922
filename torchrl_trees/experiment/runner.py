"""One distillation run of a Hydra config, from checks to a complete run directory."""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_trees.collectors import fidelity_text
from torchrl_trees.direct import search
from torchrl_trees.distillation import DistillResult, distill
from torchrl_trees.experiment.config import (
    check_added_keys,
    close_logger,
    config_hash,
    distill_kwargs,
    load_oracle_from_config,
    make_logger,
    oracle_free,
    search_kwargs,
)
from torchrl_trees.rundir import RunDir

__all__ = ["RunOutcome", "one_line", "run"]

logger = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """What :func:`run` did in ``directory``.

    Attributes:
        directory: the run directory.
        summary: the content of its ``summary.json``.
        result: the :class:`~torchrl_trees.distillation.DistillResult`, or ``None`` when the directory
            already held this config's complete run and nothing was run (``skipped``).
    """

    directory: Path
    summary: dict[str, Any]
    result: DistillResult | None

    @property
    def skipped(self) -> bool:
        return self.result is None


def run(cfg: DictConfig, output_dir: str | os.PathLike) -> RunOutcome:
    """Check ``cfg``, load the oracle, distil, and write a complete run into ``output_dir``.

    ``oracle=none`` (``conf/oracle/none.yaml``) loads no oracle and searches the tree for return
    directly (:func:`torchrl_trees.direct.search`, method ``DIRECT+OPCT``) into the same files.

    Every option is checked and the oracle loaded before anything is written. If ``output_dir``
    already holds this config's complete run (``summary.json`` with the same
    :func:`~torchrl_trees.experiment.config_hash`), nothing is run; another config's run there is
    refused (:class:`~torchrl_trees.rundir.RunDirectoryError`); an unfinished one is removed
    first (:meth:`~torchrl_trees.rundir.RunDir.claim`). The run then writes, in this order,
    ``config.yaml`` (the resolved config, with its hash), ``tree.pt``, ``tree.txt``, the logger's
    files (``tensorboard/`` events or ``csv/``) and, last, ``summary.json`` (all atomically; the
    summary records ``config_hash``). A logger that fails costs its curves, never the results.

    Example (the packaged configs, :data:`~torchrl_trees.experiment.CONF_DIR`):
        >>> from hydra import compose, initialize_config_dir                 # doctest: +SKIP
        >>> from torchrl_trees.experiment import CONF_DIR                    # doctest: +SKIP
        >>> with initialize_config_dir(str(CONF_DIR), version_base=None):    # doctest: +SKIP
        ...     cfg = compose("config", overrides=["experiment=quick", "env=cartpole"])
        >>> outcome = run(cfg, "runs/cartpole")                              # doctest: +SKIP
        >>> outcome.skipped, outcome.summary["test_return_mean"]             # doctest: +SKIP
        (False, 500.0)
    """
    output_dir = Path(output_dir)
    try:
        _check_command_line()
        direct = oracle_free(cfg)  # oracle=none: a search for return, no oracle to load
        kwargs = search_kwargs(cfg) if direct else distill_kwargs(cfg)
        digest = config_hash(cfg)
        oracle = None if direct else load_oracle_from_config(cfg)
    except Exception:
        _discard_unused_run_dir(output_dir)  # a refused config leaves no empty run directory
        raise
    run_dir = RunDir(output_dir)
    with run_dir.claim(digest) as complete:
        if complete is not None:
            logger.info("skipping %s, complete (config hash %s)", output_dir, digest)
            return RunOutcome(output_dir, complete, None)
        run_dir.write_config(f"# resolved config of this run; config hash {digest}\n"
                             + OmegaConf.to_yaml(cfg, resolve=True))
        logger_ = make_logger(cfg, output_dir)
        try:
            result = search(logger_=logger_, **kwargs) if direct else distill(oracle, logger_=logger_, **kwargs)
            result.config["oracle"] = OmegaConf.to_container(cfg.oracle, resolve=True)
            paths = result.save_tree(output_dir)  # the results first, whatever the logger does
        finally:
            close_logger(logger_)
        paths["summary"] = result.save_summary(output_dir, config_hash=digest)  # last: complete
    logger.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return RunOutcome(output_dir, result.summary() | {"config_hash": digest}, result)


def _discard_unused_run_dir(directory: str | os.PathLike) -> None:
    """Remove ``directory`` if it holds only what Hydra writes before a job starts, then its parents
    that this leaves empty.

    For a config refused before any work: Hydra has already created its run directory with
    ``.hydra/`` and an empty job log, and the folders above it (``outputs/<env>/``). A directory with
    anything else in it is left alone. Parents are removed only while empty, inside the working
    directory and below its first level (Hydra's ``outputs`` root, kept): never the working
    directory, a folder outside it, or one that holds anything.
    """
    from hydra.core.hydra_config import HydraConfig

    directory = Path(directory)
    if not directory.is_dir():
        return
    parent = directory.absolute().parent.resolve()
    entries = list(directory.iterdir())
    hydra_only = all(
        (p.name == ".hydra" and p.is_dir() and not p.is_symlink())
        or (p.suffix == ".log" and p.is_file() and p.stat().st_size == 0)
        for p in entries
    )
    if not hydra_only:
        return
    for p in entries:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    # the directory the command was started in (Hydra's runtime.cwd, the same with chdir: false)
    root = Path(HydraConfig.get().runtime.cwd if HydraConfig.initialized() else Path.cwd()).resolve()
    try:
        directory.rmdir()
        while root in parent.parents and parent.parent != root:  # below root's children only
            parent.rmdir()  # refuses a directory that holds anything
            parent = parent.parent
    except OSError:
        return


def _check_command_line() -> None:
    """Under Hydra: refuse ``+key=value`` overrides that add keys the config tree does not have."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        hydra_cfg = HydraConfig.get()
        groups = {str(k).split("/")[0] for k in hydra_cfg.runtime.choices}
        check_added_keys(list(hydra_cfg.overrides.task), groups)


def _plain(value: Any) -> Any:
    """A summary's string as one printable line (a relaunch prints a file's content to a terminal:
    no escape sequences, no forged lines); other values as they are."""
    if not isinstance(value, str):
        return value
    text = "".join(c if c.isprintable() else "?" for c in value)
    return text if len(text) <= 100 else f"{text[:100]}…"


def one_line(summary: dict[str, Any]) -> str:
    """A one-line account of a finished run, from its summary (``DistillResult.summary()``); the
    distance travelled (locomotion), fidelity, env steps and steps per second where the summary has
    them (older ones do not)."""
    s = {k: _plain(v) for k, v in summary.items()}
    fidelity = f", {fidelity_text(s['fidelity'])}" if "fidelity" in s else ""
    steps, rate = (s.get(k) if isinstance(s.get(k), dict) else {} for k in ("env_steps", "steps_per_second"))
    work = f", {steps['total']:,} env steps" if isinstance(steps.get("total"), int) else ""
    speed = f" ({rate['total']:,.0f} steps/s)" if isinstance(rate.get("total"), int | float) else ""
    oracle = "" if s["oracle_return"] is None else f", oracle {s['oracle_return']:.1f}"
    moved = s.get("test_distance_mean")
    if isinstance(moved, int | float):  # a locomotion task: a return without distance is no gait
        by = s.get("oracle_distance_mean")
        moved = f", moved {moved:.2f} m{f' (oracle {by:.2f} m)' if isinstance(by, int | float) else ''}"
    else:
        moved = ""
    std = "" if s["test_return_std"] is None else f" ± {s['test_return_std']:.1f}"
    episodes = f"{s['test_episodes']} episode{'s' if s['test_episodes'] != 1 else ''}"
    if s["reward_threshold"] is None:
        solved = "threshold n/a"
    else:
        solved = f"{'solved' if s['solved'] else 'not solved'}, threshold {s['reward_threshold']:g}"
    return (
        f"{s['env']} {s['sampler'].upper()}+{s['tree'].upper()}{'+R' if s.get('refine') else ''} depth {s['depth']} seed {s['seed']}: "
        f"test return {s['test_return_mean']:.1f}{std} over {episodes}{moved} "
        f"({solved}; "
        f"selection {s['selection_return']:.1f}{oracle}), {s['n_parameters']} parameters{fidelity}{work}, "
        f"{s['wall_time']['total']:.1f} s{speed}"
    )
