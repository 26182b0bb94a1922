"""Shallower trees, lever by lever: per env the solved depth with and without each lever, from a sweep.

    python benchmarks/levers.py docs/results/sweep

Reads the run summaries of a sweep (``torchrl_trees.report``'s reader) and prints, per env, one row
per protocol found there, named by method and oracle algorithm:

- ``ITER+OPCT`` (the paper's protocol, ``experiment=paper_grid final_episodes=0``): no lever;
- ``ITER+OPCT+R`` (``experiment=shallowest``): lever 1, return-driven refinement of the ITER tree;
- a second oracle algorithm for the same env (``[dqn]`` beside ``[ppo]``): lever 3, the oracle.

Columns: the shallowest depth whose mean held-out test return over the seeds reaches the threshold
(``d+`` when no depth run does; ``*`` when shallower depths were not run), the mean and the worst
seed's test return at that depth, the same method's mean at the depth the refined protocol solves at
(the lever's effect at equal depth), and the mean wall time per run at that depth. Depths are those
each protocol ran: a depth below the ones run counts as not run, not as unsolved. The sum row adds the solved
depths where every env has one. Which sweep produced which rows is the sweep's own business: the
commands are in ``docs/results/README.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from collections import defaultdict

from torchrl_trees.report.grid import ENV_ORDER, Grid, column_sum
from torchrl_trees.report.summaries import load_sweep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", help="a sweep directory (any tree of run directories)")
    parser.add_argument("--methods", nargs="*", default=["ITER+OPCT", "ITER+OPCT+R"],
                        help="methods to list (default: ITER+OPCT and ITER+OPCT+R)")
    args = parser.parse_args()
    runs = [r for r in load_sweep(args.sweep).runs if r.method in args.methods]
    algorithms = defaultdict(set)
    for r in runs:
        algorithms[r.env].add(r.oracle.get("algorithm", "?"))
    groups = defaultdict(list)  # protocol label -> runs
    for r in runs:
        several = len(algorithms[r.env]) > 1
        groups[r.method + (f" [{r.oracle.get('algorithm', '?')}]" if several else "")].append(r)
    grids = {label: Grid(group) for label, group in groups.items()}
    labels = sorted(grids, key=lambda k: (args.methods.index(k.split(" ")[0]), k))
    refined_depth = {env: grid.min_depth(env, grid.methods[0], "solved").depth
                     for label, grid in grids.items() if "+R" in label for env in grid.envs}
    envs = [e for e in ENV_ORDER if any(e in g.envs for g in grids.values())]
    print(f"{len(runs)} runs from {args.sweep}\n")
    print("| env | protocol | solved at | test mean | worst seed | seeds | at the +R solved depth | time per run |")
    print("|---|---|---|---|---|---|---|---|")
    entries = defaultdict(list)
    for env in envs:
        for label in labels:
            grid = grids[label]
            if env not in grid.envs:
                continue
            method = grid.methods[0]
            entry = grid.min_depth(env, method, "solved")
            if entry.depth is not None and set(range(1, entry.depth)) - set(grid.depths[env]):
                entry = dataclasses.replace(entry, flagged=True)  # a shallower depth was not run
            entries[label].append(entry)
            at = grid.runs_of(env, method, entry.depth) if entry.depth is not None else []
            tests = [r.test_return for r in at]
            wall = statistics.fmean(r.wall_time["total"] for r in at) if at else None
            depth = refined_depth.get(env)
            cell = grid.cell(env, method, depth) if depth is not None else None
            print(f"| {env} | {label} | {entry} | {_f(statistics.fmean(tests) if tests else None)} | "
                  f"{_f(min(tests, default=None))} | {len(tests)} | "
                  f"{'—' if cell is None else f'd{depth}: {cell.mean:.1f}'} | "
                  f"{'—' if wall is None else f'{wall:.0f} s'} |")
    print()
    for label in labels:
        missing = len(envs) - len(entries[label])
        print(f"{label}: sum of solved depths {column_sum(entries[label]) if not missing else '—'}"
              f"{f' ({missing} env(s) not run)' if missing else ''}")


def _f(x: float | None) -> str:
    return "—" if x is None else f"{x:.1f}"


if __name__ == "__main__":
    main()
