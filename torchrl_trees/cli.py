"""The ``torchrl-trees`` command (also ``python -m torchrl_trees``): one word picks the job.

    torchrl-trees distill env=pendulum depth=5          # examples/iter.py (sampler=eps|bb: the others)
    torchrl-trees distill -m env=cartpole,pendulum depth=1,2,3 seed=0,1
    torchrl-trees explain run_dir=outputs/pendulum/iter-opct-d5-s0-<hash>
    torchrl-trees report multirun/<date> --out report

``distill`` and ``explain`` are Hydra applications of the configs shipped in the package
(:data:`~torchrl_trees.experiment.CONF_DIR`): every word after the subcommand is Hydra's
(``key=value`` overrides, ``-m``, ``--help``, ``--cfg job``), and the run directories are relative
to the working directory (``outputs/...``, ``multirun/...``) as with the example scripts, which are
these same applications (:func:`hydra_app`). ``report`` takes the arguments of
``python -m torchrl_trees.report``. Oracle training is not a subcommand: its builders live in the
repository's ``examples/train_oracle*.py``, not in the package.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from omegaconf import DictConfig

__all__ = ["distill_job", "explain_job", "hydra_app", "main"]

PROG = "torchrl-trees"


def distill_job(cfg: DictConfig) -> float:
    """The task of ``conf/config.yaml`` (``eps.yaml``, ``bb.yaml``): one run into Hydra's output dir."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from torchrl_trees.experiment import one_line, run
    from torchrl_trees.rundir import RunDirectoryError

    try:
        outcome = run(cfg, HydraConfig.get().runtime.output_dir)
    except (ValueError, RunDirectoryError, FileNotFoundError, ImportError) as err:
        if HydraConfig.get().mode != RunMode.RUN:
            raise  # a sweep's launcher reports its failed jobs itself
        # a refused config or input: the message says what and how to fix; no traceback
        print(f"error: {err}", file=sys.stderr)  # noqa: T201
        raise SystemExit(1) from None
    if outcome.skipped:
        print(f"skipping {outcome.directory}, complete: {one_line(outcome.summary)}")  # noqa: T201
    else:
        print(one_line(outcome.summary))  # noqa: T201
    return outcome.summary["test_return_mean"]  # for sweepers that optimise the test return


def explain_job(cfg: DictConfig) -> None:
    """The task of ``conf/explain.yaml``: explain every run under ``cfg.run_dir``."""
    from omegaconf import OmegaConf

    from torchrl_trees.explain import explain_run, find_runs

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    runs = find_runs(Path(cfg.run_dir).expanduser())
    if not runs:
        raise SystemExit(f"no run directory (with a summary.json) under {cfg.run_dir!r}")
    features = OmegaConf.to_container(cfg.features) if cfg.features is not None else None
    for run_dir in runs:
        result = explain_run(
            run_dir, episodes=cfg.episodes, resolution=cfg.resolution, features=features,
            episode=cfg.episode, max_distance_nodes=cfg.max_distance_nodes,
            sensitivity_step=cfg.sensitivity_step, threshold_mode=cfg.threshold_mode,
            tensorboard=cfg.tensorboard, dpi=cfg.dpi, progress=cfg.progress, num_threads=cfg.num_threads,
            oracle=cfg.get("oracle"),
        )
        cost = ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items())
        print(f"{result.markdown} ({cost})")  # noqa: T201


TASKS: dict[str, Callable] = {"config": distill_job, "eps": distill_job, "bb": distill_job,
                              "explain": explain_job}
"""The task of each top-level config of :data:`~torchrl_trees.experiment.CONF_DIR` that has one."""


def hydra_app(config_name: str) -> Callable[[], None]:
    """The ``@hydra.main`` application of ``CONF_DIR/<config_name>.yaml``: call it to parse
    ``sys.argv`` and run (what ``examples/iter.py``, ``eps.py``, ``bb.py`` and ``explain.py`` do)."""
    import hydra

    # importing torchrl_trees.experiment registers ${config_hash:}, used in the run directories' names
    from torchrl_trees.experiment import CONF_DIR

    return hydra.main(config_path=str(CONF_DIR), config_name=config_name,
                      version_base=None)(TASKS[config_name])


def _hydra_command(config_name: str) -> Callable[[list[str]], int]:
    def command(args: list[str]) -> int:
        argv = sys.argv
        sys.argv = [argv[0] if argv else PROG, *args]  # Hydra parses sys.argv: the subcommand is ours
        try:
            hydra_app(config_name)()
        finally:
            sys.argv = argv
        return 0
    return command


def _report(args: list[str]) -> int:
    from torchrl_trees.report.__main__ import main as report_main

    return report_main(args)


COMMANDS: dict[str, tuple[Callable[[list[str]], int], str, str]] = {
    "distill": (_hydra_command("config"),
                "distil an oracle into a tree (Hydra overrides; -m sweeps; --help lists the groups)",
                "distill env=pendulum depth=5 [sampler=eps tree=cart experiment=quick ...]"),
    "explain": (_hydra_command("explain"),
                "explain finished runs into <run dir>/explain/ (Hydra overrides)",
                "explain run_dir=outputs/pendulum/iter-opct-d5-s0-<hash>"),
    "report": (_report,
               "Figure 2 and Tables 2-4 of the paper from a sweep's runs",
               "report multirun/<date> --out report [--tensorboard]"),
}
"""Each subcommand: its function of the remaining arguments, a summary, and an example."""


def usage() -> str:
    """What ``torchrl-trees --help`` prints."""
    lines = [f"usage: {PROG} {{{','.join(COMMANDS)}}} [ARGS ...]", "",
             "Distil deep-RL agents into shallow oblique decision trees.", "", "subcommands:"]
    for name, (_, summary, example) in COMMANDS.items():
        lines += [f"  {name:<9}{summary}", f"{'':13}{PROG} {example}"]
    lines += ["", f"`{PROG} SUBCOMMAND --help` shows a subcommand's options. Runs go to outputs/ (one run)",
              "and multirun/ (-m) under the current directory. Oracle training is no subcommand:",
              "examples/train_oracle.py of a clone of the repository trains and ships oracles."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``torchrl-trees SUBCOMMAND ARGS...`` (``argv`` defaults to ``sys.argv[1:]``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage(), file=sys.stdout if args else sys.stderr)
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"{PROG}: unknown subcommand {name!r} (choose from {', '.join(COMMANDS)})\n\n{usage()}",  # noqa: T201
              file=sys.stderr)
        return 2
    return COMMANDS[name][0](rest)
