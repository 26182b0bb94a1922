"""A sweep directory in, ``report.md`` and the figures out."""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from torchrl_trees import _markdown as md
from torchrl_trees._io import atomic_write
from torchrl_trees.report.figures import figure2
from torchrl_trees.report.grid import Grid
from torchrl_trees.report.summaries import Run, Sweep, load_sweep, method_name
from torchrl_trees.report.tables import figure_table, table2, table3, table4

__all__ = ["oracle_facts", "write_report"]

logger = logging.getLogger(__name__)

_PATH_CHARS = 1000  # paths and skip reasons are cut beyond this many characters, settings beyond 2000
_SETTING_CHARS = 2000
_GRID_KEYS = {"env", "sampler", "tree", "depth", "seed", "oracle", "config_hash"}

DEFINITIONS = """\
- **Cell**: one env, method (sampler + tree) and depth; its value is the mean over seeds of the runs'
  returns, ± their sample standard deviation (n − 1; none for one seed).
- **Test return**: a run's `test_return_mean`, the final tree on fresh episodes never used for
  selection. **Selection return**: a run's `selection_return`, the return the tree was picked by
  (the paper reports this one).
- **Fidelity** (beside each method in Figure 2's numbers): how closely the tree acts like the
  oracle on the states of its test episodes, a run's `fidelity`: the share of equal actions
  (discrete) or R² = 1 − SSE/SST of the tree's actions against the oracle's (continuous, clipped to
  the action bounds); `n/a` for runs that did not record it. A high return at a low fidelity is a
  tree that found another way to score than the oracle's.
- **Solved**: the cell's mean return ≥ the env's threshold (the summaries' `reward_threshold`).
  **Surpass**: the cell's mean return > the oracle's return, the mean of the summaries'
  `oracle_return` for the env (no oracle measured: `—`).
- **Minimum depth** (Tables 2a, 2b): the shallowest depth whose cell satisfies the criterion;
  `d+` (the paper's `10+`): not reached at any depth investigated, `d` the deepest one this
  method ran completely.
- **Missing runs**: an env's expected seeds are all seeds any of its runs used. A cell with fewer
  is *incomplete*: shown with its `n` (e.g. `n=2/3`) in Figure 2's numbers and with an open marker
  in the plot, and skipped like a missing depth by Tables 2 and 4. An entry marked `*` counts only
  the complete depths because some depth is missing or incomplete. `—`: not run, or nothing to
  compute from; never a number. Sums carry `+` / `*` from their entries, and are `—` if an entry is.
- Paper columns: the paper's published numbers; its sums are recomputed over the rows shown (equal
  to the published sums when all seven envs are shown). The paper ran no BB + CART.
"""


def oracle_facts(runs: Iterable[Run]) -> tuple[dict[str, int | None], dict[str, str | None]]:
    """Per env, the oracle's parameter count and algorithm, from the summaries.

    Where the summaries do not record them and the runs used the env's shipped oracle (a registry
    env, ``config.oracle.path`` null), the parameters are counted from its shipped checkpoint. An
    oracle file a summary names is never opened (a summary may come from anywhere): such an env's
    count is ``None`` (printed ``—``), as is that of an env whose runs all ran without an oracle
    (``oracle=none``, DIRECT).
    """
    from torchrl_trees.envs import ENVS

    first: dict[str, Run] = {}
    for run in runs:
        if run.oracle.get("algorithm") != "none":  # a search without an oracle (DIRECT) has none to count
            first.setdefault(run.env, run)
    params: dict[str, int | None] = {}
    algorithms: dict[str, str | None] = {}
    for env in {run.env for run in runs} - set(first):
        params[env] = algorithms[env] = None
    for env, run in first.items():
        algorithms[env] = run.oracle.get("algorithm")
        params[env] = run.oracle_parameters
        if params[env] is not None or algorithms[env] == "sb3":
            continue
        if run.oracle.get("path") is not None:
            logger.info("%s: not counting the parameters of the oracle its summaries name (%s); "
                        "the report opens no file a summary points to", env, run.path)
            continue
        if env not in ENVS:
            continue
        try:
            from torchrl_trees.oracles import load_oracle

            actor = load_oracle(env)  # a registry name: the checkpoint shipped with the package
        except (FileNotFoundError, ValueError, RuntimeError, KeyError) as err:
            logger.warning("cannot count the %s oracle's parameters: %s", env, err)
            continue
        params[env] = sum(p.numel() for p in actor.parameters())
        algorithms[env] = getattr(actor, "oracle_info", {}).get("algorithm", algorithms[env])
    return params, algorithms


def _settings(runs: list[Run]) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """The distillation settings shared by all runs, and those that differ (with their values)."""
    values: dict[str, list[Any]] = {}
    for run in runs:
        for key, value in run.config.items():
            if key in _GRID_KEYS:
                continue
            seen = values.setdefault(key, [])
            if value not in seen:
                seen.append(value)
    missing = {k for k in values if any(k not in r.config for r in runs)}
    common = {k: v[0] for k, v in values.items() if len(v) == 1 and k not in missing}
    differ = {k: v for k, v in values.items() if k not in common}
    return common, differ


def _save_png(fig, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    atomic_write(path, lambda f: f.write(buffer.getvalue()))


def _markdown(sweep: Sweep, grid: Grid, oracle_params, oracle_algorithms, figure: str) -> str:
    """The report's text; every string from the summaries (names, paths, messages) is escaped."""
    common, differ = _settings(sweep.runs)
    lines = [
        "# Distillation report",
        "",
        f"Read **{len(sweep.runs)} runs** (`summary.json` files) from the sweep "
        f"{md.code(sweep.root, limit=_PATH_CHARS)}; "
        f"ignored **{len(sweep.incomplete)} incomplete run directories** (no `summary.json`) and "
        f"skipped **{len(sweep.problems)} summaries** (listed at the end).",
        "",
        f"Envs: {', '.join(md.text(e) for e in grid.envs) or '—'}. Methods: "
        f"{', '.join(md.text(method_name(s, t)) for s, t in grid.methods) or '—'}.",
        "",
        "## Definitions",
        "",
        DEFINITIONS,
    ]
    if not sweep.runs:
        lines += ["No finished runs: nothing to tabulate."]
    else:
        lines += ["## Figure 2: test return vs depth", "", f"![Figure 2]({figure})", ""]
        for env in grid.envs:
            oracle = grid.oracle_return[env]
            lines += [
                f"### {md.text(env)}", "",
                f"Threshold {grid.threshold[env]:g}; oracle return "
                f"{'—' if oracle is None else f'{oracle:.2f}'}; seeds {grid.seeds[env]}.", "",
                figure_table(grid, env), "",
            ]
        for label, criterion in (("2a: minimum depth to solve the env", "solved"),
                                 ("2b: minimum depth to surpass the oracle", "surpass")):
            for value, name in (("test", "held-out test return"),
                                ("selection", "selection return (the paper's measure)")):
                lines += [f"## Table {label} — on the {name}", "",
                          table2(grid, criterion, value), ""]
        lines += ["## Table 3: computation time", "",
                  "Seconds, mean over the runs of each env and method. Paper: OPCT trees, "
                  "n_s = 30,000, all depths 1..10 per run (t_run) and 10 OPCTs fitted and "
                  "evaluated (t_OPCT), on an i7-10700K.", "", table3(grid), ""]
        lines += ["## Table 4: oracle and tree parameters", "",
                  "Oracle parameters: the deterministic actor the runs distilled (ours); the paper "
                  "counts every network of its SB3 model (e.g. DQN's Q and target networks). Tree "
                  "parameters: mean over seeds at the solved depth of Table 2a (test return).", "",
                  table4(grid, oracle_params, oracle_algorithms), ""]
        lines += ["## Settings", "", "Shared by all runs: " + (", ".join(
            md.code(f"{k}={v}", limit=_SETTING_CHARS) for k, v in sorted(common.items())) or "—") + "."]
        if differ:
            lines += ["", "**Runs differ in** (the tables mix them): " + "; ".join(
                f"{md.code(k)} ∈ {md.code(v, limit=_SETTING_CHARS)}" for k, v in sorted(differ.items())) + "."]
        lines += [""]
    if sweep.problems or sweep.incomplete:
        lines += ["## Skipped", ""]
        lines += [f"- {md.code(p, limit=_PATH_CHARS)}: {md.text(reason, limit=_PATH_CHARS)}"
                  for p, reason in sweep.problems]
        lines += [f"- {md.code(p, limit=_PATH_CHARS)}: incomplete (no summary.json)" for p in sweep.incomplete]
        lines += [""]
    return "\n".join(lines)


def write_report(sweep_dir: str | os.PathLike, out: str | os.PathLike, *,
                 tensorboard: bool = False) -> Path:
    """Read the sweep's summaries and write ``out/report.md`` and ``out/figure2_test.png``.

    Args:
        sweep_dir: a directory of runs (any depth of nesting); only ``summary.json`` files are read.
        out: where the report goes (created; may lie inside ``sweep_dir``).
        tensorboard: also log the figures to TensorBoard in ``out/tb``.

    Returns:
        the path of ``report.md``.

    Example:
        >>> import tempfile
        >>> write_report(tempfile.mkdtemp(), tempfile.mkdtemp()).name
        'report.md'
    """
    out = Path(out)
    sweep = load_sweep(sweep_dir, exclude=(out,))
    grid = Grid(sweep.runs)
    oracle_params, oracle_algorithms = oracle_facts(sweep.runs)
    figure = "figure2_test.png"
    if sweep.runs:
        figures = {"figure2/test_return": figure2(grid, "test"),
                   "figure2/selection_return": figure2(grid, "selection")}
        _save_png(figures["figure2/test_return"], out / figure)
        _save_png(figures["figure2/selection_return"], out / "figure2_selection.png")
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            with SummaryWriter(str(out / "tb")) as writer:
                for tag, fig in figures.items():
                    writer.add_figure(tag, fig, close=False)
    text = _markdown(sweep, grid, oracle_params, oracle_algorithms, figure)
    path = atomic_write(out / "report.md", lambda f: f.write(text), binary=False)
    logger.info("wrote %s (%d runs)", path, len(sweep.runs))
    return path
