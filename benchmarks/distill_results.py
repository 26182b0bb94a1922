"""Distillation results: test return of the returned tree per (env, sampler, tree, depth), over seeds.

    python benchmarks/distill_results.py                       # the default table (see RUNS)
    python benchmarks/distill_results.py --runs pendulum:iter:opct:5 --seeds 0 1 2

Every run uses the paper's protocol (the defaults of ``distill``); the test return is measured on 100
episodes whose seeds never took part in selection. Prints a Markdown table with the mean over seeds of
the per-run test means, the worst seed, the paper's reward threshold, the oracle on the same test
episodes, and the wall time per run.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time

import torch

from torchrl_trees.distillation import distill
from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import load_oracle, zoo_path

RUNS = [
    "cartpole:iter:opct:1",
    "mountaincar:iter:opct:1",
    "mountaincar_continuous:iter:opct:1",
    "acrobot:iter:opct:1",
    "lunarlander:iter:opct:2",
    "pendulum:iter:opct:5",
    "pendulum:eps:opct:5",
    "pendulum:bb:opct:5",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="*", default=RUNS, help="env:sampler:tree:depth entries")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    print(f"{len(args.seeds)} seeds per row ({args.seeds}); {os.cpu_count()} CPU cores\n")
    print("| env | sampler | tree | depth | test return (mean over seeds) | worst seed | threshold | "
          "solved | oracle | parameters | wall time / run |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        env, sampler, tree, depth = run.split(":")
        if not zoo_path(env).is_file():
            print(f"| {env} | {sampler} | {tree} | {depth} | no shipped oracle | | | | | | |", flush=True)
            continue
        oracle = load_oracle(env)
        tests, oracles, times, params = [], [], [], []
        for seed in args.seeds:
            t0 = time.perf_counter()
            result = distill(oracle, env, sampler=sampler, tree=tree, depth=int(depth), seed=seed,
                             progress=False)
            times.append(time.perf_counter() - t0)
            tests.append(result.test_return)
            oracles.append(float(result.oracle_returns.mean()))
            params.append(result.tree.n_parameters())
        threshold = ENVS[env].reward_threshold
        mean = statistics.fmean(tests)
        print(f"| {env} | {sampler.upper()} | {tree.upper()} | {depth} | {mean:.1f} | {min(tests):.1f} | "
              f"{threshold:g} | {'yes' if mean >= threshold else 'no'} | {statistics.fmean(oracles):.1f} | "
              f"{statistics.fmean(params):.0f} | {statistics.fmean(times):.0f} s |", flush=True)


if __name__ == "__main__":
    main()
