"""The report's tables as Markdown: Figure 2's numbers, Tables 2a/2b, 3 and 4, ours beside the paper's."""

from __future__ import annotations

import statistics
from collections.abc import Sequence

from torchrl_trees import _markdown as md
from torchrl_trees.envs import ENVS
from torchrl_trees.report import paper
from torchrl_trees.report.grid import DepthEntry, Grid, column_sum
from torchrl_trees.report.summaries import method_name

__all__ = ["figure_table", "table2", "table3", "table4"]

MISSING = "—"


def _method(method) -> str:
    return md.text(method_name(*method))


def _sec(x: float | None) -> str:
    return MISSING if x is None else f"{x:.4g}"


def _cell(cell, digits: int, missing: str = MISSING) -> str:
    """``mean ± std``, with ``(n=2/3)`` for fewer seeds than the env's grid; ``missing`` for none."""
    if cell is None:
        return missing
    text = f"{cell.mean:.{digits}f}" + ("" if cell.std is None else f" ± {cell.std:.{digits}f}")
    return text if cell.complete else f"{text} (n={cell.n}/{cell.expected})"


def figure_table(grid: Grid, env: str, value: str = "test") -> str:
    """Figure 2's numbers for ``env``: per depth and method, ``mean ± std`` over seeds, and beside
    each method the trees' fidelity to the oracle the same way (``n/a``: no run of the cell has one).

    A cell with fewer seeds than the env's grid reads ``mean ± std (n=2/3)``; a missing one ``—``.
    """
    header = ["depth", *(h for m in grid.methods for h in (_method(m), f"{_method(m)} fidelity"))]
    rows = []
    for depth in grid.depths[env]:
        row: list[object] = [depth]
        for method in grid.methods:
            cell = grid.cell(env, method, depth, value)
            row += [_cell(cell, 2), _cell(grid.cell(env, method, depth, "fidelity"), 3,
                                          MISSING if cell is None else "n/a")]
        rows.append(row)
    return md.table(header, rows)


def table2(grid: Grid, criterion: str, value: str = "test") -> str:
    """Table 2a (``criterion="solved"``) or 2b (``"surpass"``): minimum depth per env and method,
    each beside the paper's, with column sums (the paper's sums are over the rows shown)."""
    published = paper.TABLE_2A if criterion == "solved" else paper.TABLE_2B
    header = ["env"]
    for method in grid.methods:  # a paper column beside each method the paper has
        header += [_method(method)] + ([f"{_method(method)} (paper)"]
                                       if method in paper.PAPER_METHODS else [])
    rows, ours, theirs = [], {m: [] for m in grid.methods}, {m: [] for m in grid.methods}
    for env in grid.envs:
        row: list[object] = [md.text(env)]
        for method in grid.methods:
            entry = grid.min_depth(env, method, criterion, value)
            ours[method].append(entry)
            row.append(entry)
            if method in paper.PAPER_METHODS:
                published_entry = published.get(env, {}).get(method)
                theirs[method].append(published_entry)
                row.append(MISSING if published_entry is None else published_entry)
        rows.append(row)
    sums: list[object] = ["**sum**"]
    for method in grid.methods:
        sums.append(column_sum(ours[method]))
        if method in paper.PAPER_METHODS:
            sums.append(column_sum([DepthEntry(None) if e is None else DepthEntry(*paper.depth_value(e))
                                    for e in theirs[method]]))
    return md.table(header, [*rows, sums])


def _mean(values: Sequence[float]) -> float | None:
    return statistics.fmean(values) if values else None


def table3(grid: Grid) -> str:
    """Table 3: seconds per run (fitting / evaluation / labelling / total) and per iteration, means
    over the runs of each env and method; ``all depths``: one seed's runs at every depth of the
    grid, summed (the paper's t_run), mean over the seeds that have them all."""
    header = ["env", "method", "runs", "total [s]", "fitting [s]", "evaluation [s]",
              "labelling [s]", "iterations", "per iteration [s]", "fit / it [s]", "eval / it [s]",
              "label / it [s]", "all depths [s]", "paper t_run [s]", "paper t_OPCT [s]"]
    rows = []
    for env in grid.envs:
        for method in grid.methods:
            runs = grid.runs_of(env, method)
            if not runs:
                continue
            wall = {k: _mean([r.wall_time[k] for r in runs]) for k in ("total", "fitting",
                                                                     "evaluation", "labelling")}
            per_it = [_run_iteration_means(r) for r in runs if r.iteration_times]
            iteration = [_mean([p[i] for p in per_it]) for i in range(4)] if per_it else [None] * 4
            all_depths = []
            for seed in grid.seeds[env]:
                totals = [r.wall_time["total"] for r in runs if r.seed == seed]
                if len(totals) == len(grid.depths[env]):
                    all_depths.append(sum(totals))
            published = paper.TABLE_3.get((env, method[0])) if method[1] == "opct" else None
            rows.append([
                md.text(env), _method(method), len(runs), _sec(wall["total"]), _sec(wall["fitting"]),
                _sec(wall["evaluation"]), _sec(wall["labelling"]),
                f"{statistics.fmean(len(r.iteration_times) for r in runs):.3g}",
                *(_sec(x) for x in iteration), _sec(_mean(all_depths)),
                MISSING if published is None else f"{published[0]:.2f} ± {published[1]:.2f}",
                MISSING if published is None else f"{published[2]:.2f} ± {published[3]:.2f}",
            ])
    return md.table(header, rows)


def _run_iteration_means(run) -> tuple[float, float, float, float]:
    """(total, fit, eval, label) seconds per iteration of one run."""
    fit, ev, label = (statistics.fmean(t[i] for t in run.iteration_times) for i in range(3))
    return fit + ev + label, fit, ev, label


def table4(grid: Grid, oracle_parameters: dict[str, int | None],
           oracle_algorithms: dict[str, str | None]) -> str:
    """Table 4: the oracle's parameter count beside the tree's (mean over seeds) at the solved depth
    (Table 2a on the test return; ``—`` where not solved or flagged incomplete)."""
    header = ["env", "D", "oracle", "oracle parameters", "method", "solved depth",
              "tree parameters", "paper: oracle", "paper: oracle parameters",
              "paper: ITER+OPCT parameters", "paper: depth"]
    rows = []
    for env in grid.envs:
        published = paper.TABLE_4.get(env)
        for method in grid.methods:
            if not grid.has(env, method):
                continue
            entry = grid.min_depth(env, method, "solved", "test")
            params = MISSING
            if entry.depth is not None and not entry.not_reached:
                counts = [r.n_parameters for r in grid.runs_of(env, method, entry.depth)]
                params = f"{statistics.fmean(counts):.1f}"
            n_oracle = oracle_parameters.get(env)
            rows.append([
                md.text(env), len(ENVS[env].observation_names) if env in ENVS else MISSING,
                md.text(oracle_algorithms.get(env) or MISSING),
                MISSING if n_oracle is None else n_oracle, _method(method),
                entry, params,
                *((MISSING,) * 4 if published is None else published[1:]),
            ])
    return md.table(header, rows)
