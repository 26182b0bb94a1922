"""Every shipped oracle on 100 fresh-seed episodes: mean ± std return against its minimum.

    python benchmarks/oracles.py                 # all shipped oracles, seeds 1_000_000 + i
    python benchmarks/oracles.py --seed 5000000 --envs pendulum cartpole

Prints a Markdown table (env, algorithm, return, minimum, pass/fail, parameters, training frames,
training wall time as recorded in the checkpoint, file size). Training never uses these seeds
(training envs use the run's seed + i, periodic evaluations 10_000 + ...).
"""

from __future__ import annotations

import argparse
import os

import torch

from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import (
    MIN_RETURNS,
    episode_returns,
    load_checkpoint,
    load_oracle,
    zoo_path,
)
from torchrl_trees.oracles.common import BENCHMARK_SEED


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="*", default=sorted(ENVS), help="env names (default: all)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per oracle")
    parser.add_argument("--seed", type=int, default=BENCHMARK_SEED, help="episode i uses seed + i")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{args.episodes} episodes per oracle, seeds {args.seed}+i, {os.cpu_count()} CPU cores\n")
    print("| env | algorithm | return (mean ± std) | minimum | pass | parameters | frames | train wall time | file |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.envs:
        path = zoo_path(name)
        if not path.is_file():
            print(f"| {name} | — | not shipped | {MIN_RETURNS[name]:g} | FAIL | | | | |")
            continue
        meta = load_checkpoint(path)["metadata"]
        actor = load_oracle(name)
        returns = episode_returns(actor, name, args.episodes, seed=args.seed)
        mean, std = float(returns.mean()), float(returns.std())
        ok = "PASS" if mean >= MIN_RETURNS[name] else "FAIL"
        print(f"| {name} | {actor.oracle_info['algorithm']} | {mean:.1f} ± {std:.1f} | {MIN_RETURNS[name]:g} "
              f"| {ok} | {meta['num_parameters']:,} | {meta['frames']:,} | {meta['wall_time_s']:.0f} s "
              f"| {path.stat().st_size / 1024:.0f} KiB |", flush=True)


if __name__ == "__main__":
    main()
