"""Every shipped oracle on 100 fresh-seed episodes: mean ± std return against its minimum.

    python benchmarks/oracles.py                 # all shipped oracles, seed 1_000_000
    python benchmarks/oracles.py --seed 5000000 --envs pendulum cartpole

The episodes are ``evaluate(actor, env, episodes=100, seed=seed, backend="gym")``: gymnasium's own
envs with the true reward, episode ``e`` reset with the ``e``-th seed of
``numpy.random.SeedSequence(seed)`` (``evaluate``'s rule). Prints a Markdown table (env, algorithm,
return, minimum, pass/fail, parameters, training frames, training wall time as recorded in the
checkpoint, file size). Training never uses seed 1_000_000's episodes.
"""

from __future__ import annotations

import argparse
import os

import torch

from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import (
    BENCHMARK_SEED,
    MIN_RETURNS,
    load_checkpoint,
    load_oracle,
    zoo_path,
)
from torchrl_trees.rollout import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="*", default=sorted(ENVS), help="env names (default: all)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per oracle")
    parser.add_argument("--seed", type=int, default=BENCHMARK_SEED, help="evaluate's episode seed")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{args.episodes} episodes per oracle (gymnasium), seed {args.seed}, {os.cpu_count()} CPU cores\n")
    print("| env | algorithm | return (mean ± std) | worst episode | minimum | pass | parameters | frames "
          "| train wall time | file |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.envs:
        path = zoo_path(name)
        if not path.is_file():
            print(f"| {name} | — | not shipped | | {MIN_RETURNS[name]:g} | FAIL | | | | |")
            continue
        meta = load_checkpoint(path)["metadata"]
        actor = load_oracle(name)
        returns = evaluate(actor, name, episodes=args.episodes, seed=args.seed, backend="gym",
                           record_observations=False).returns[0]
        mean, std = float(returns.mean()), float(returns.std())
        ok = "PASS" if mean >= MIN_RETURNS[name] else "FAIL"
        print(f"| {name} | {actor.oracle_info['algorithm']} | {mean:.1f} ± {std:.1f} | {float(returns.min()):.1f} "
              f"| {MIN_RETURNS[name]:g} "
              f"| {ok} | {meta['num_parameters']:,} | {meta['frames']:,} | {meta['wall_time_s']:.0f} s "
              f"| {path.stat().st_size / 1024:.0f} KiB |", flush=True)


if __name__ == "__main__":
    main()
