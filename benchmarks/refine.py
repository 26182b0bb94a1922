"""Return-driven refinement: the ITER tree's test return before and after :func:`refine`.

    python benchmarks/refine.py                                  # pendulum d2, mountaincar d1, seeds 0 1 2
    python benchmarks/refine.py --runs pendulum:2 --seeds 0 --generations 100

Each run distils with the paper's protocol (``distill(load_oracle(env), env, depth=d, seed=s)``),
refines the returned tree with ``refine(tree, env, seed=s)``, and measures both trees on the same 100
test episodes (seeds ``derive_seed(s, "test")``, which refinement never sees). Prints one Markdown row
per run and the mean over seeds, with the reward threshold, the oracle on the test episodes and the
wall times of distillation and refinement.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time

import torch

from torchrl_trees.distillation import derive_seed, distill
from torchrl_trees.envs import ENVS, make_env
from torchrl_trees.modules import TreePolicy
from torchrl_trees.oracles import load_oracle
from torchrl_trees.refine import refine
from torchrl_trees.rollout import evaluate

RUNS = ["pendulum:2", "mountaincar:1"]


def test_return(tree, env: str, seed: int, episodes: int) -> float:
    result = evaluate(TreePolicy(tree, make_env(env).action_spec), env, episodes=episodes,
                      seed=derive_seed(seed, "test"), record_observations=False, progress=False)
    return float(result.returns.double().mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="*", default=RUNS, help="env:depth entries")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--generations", type=int, default=None, help="refine's generations (default: its own)")
    parser.add_argument("--sigma", type=float, default=None, help="refine's sigma (default: its own)")
    parser.add_argument("--test-episodes", type=int, default=100)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    options = {k: v for k, v in (("generations", args.generations), ("sigma", args.sigma)) if v is not None}
    print(f"seeds {args.seeds}; refine options {options or 'defaults'}; {os.cpu_count()} CPU cores; "
          f"{args.test_episodes} test episodes\n")
    print("| env | depth | seed | ITER test | refined test | threshold | oracle | refine selection "
          "(start -> refined) | generations | distill time | refine time |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        env, depth = run.split(":")
        oracle = load_oracle(env)
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            distilled = distill(oracle, env, depth=int(depth), seed=seed, test_episodes=args.test_episodes,
                                progress=False)
            t_distill = time.perf_counter() - t0
            t0 = time.perf_counter()
            refined = refine(distilled.tree, env, seed=seed, progress=False, **options)
            t_refine = time.perf_counter() - t0
            before = test_return(distilled.tree, env, seed, args.test_episodes)
            after = test_return(refined.tree, env, seed, args.test_episodes)
            assert abs(before - distilled.test_return) < 1e-6  # the same test episodes as distill's
            rows.append((before, after, float(distilled.oracle_returns.mean()), t_distill, t_refine))
            print(f"| {env} | {depth} | {seed} | {before:.1f} | {after:.1f} | {ENVS[env].reward_threshold:g} | "
                  f"{rows[-1][2]:.1f} | {refined.start_return:.1f} -> {refined.refined_return:.1f} | "
                  f"{len(refined.history)} | {t_distill:.1f} s | {t_refine:.1f} s |", flush=True)
        mean = [statistics.fmean(col) for col in zip(*rows, strict=True)]
        print(f"| {env} | {depth} | mean | {mean[0]:.1f} | {mean[1]:.1f} | {ENVS[env].reward_threshold:g} | "
              f"{mean[2]:.1f} | | | {mean[3]:.1f} s | {mean[4]:.1f} s |", flush=True)


if __name__ == "__main__":
    main()
