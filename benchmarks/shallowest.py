"""The shallowest protocol (``experiment=shallowest``): ITER alone vs ITER + refinement at target depths.

    python benchmarks/shallowest.py                                # the six torch envs, seeds 0 1 2
    python benchmarks/shallowest.py --runs pendulum:2 --generations 200 --episodes 30
    python benchmarks/shallowest.py --runs lunarlander:2 --max-seconds 1200

Each run is one ``distill(load_oracle(env), env, depth=d, seed=s, refine=RefineOptions(...))`` with
the project's ITER defaults (the paper's settings plus the final re-selection) and the refinement
settings of ``conf/experiment/shallowest.yaml`` unless overridden. Both numbers of a row are on the
same 100 held-out test episodes: the selected tree before refinement (``unrefined_test_return``,
"ITER") and after ("ITER+R"). Per env the table gives the mean and the worst seed; *solved* means the
mean over seeds reaches the env's reward threshold. ``--jsonl`` appends one record per run.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import time
from dataclasses import asdict
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_trees.distillation import distill
from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import load_oracle
from torchrl_trees.refine import RefineOptions, refine_options

RUNS = ["acrobot:1", "cartpole:1", "mountaincar:1", "mountaincar_continuous:1", "pendulum:2",
        "cartpole_swingup:3"]
SHALLOWEST_YAML = Path(__file__).resolve().parents[1] / "torchrl_trees" / "conf" / "experiment" / "shallowest.yaml"


def shallowest_options(env: str) -> RefineOptions:
    """The refinement settings of ``conf/experiment/shallowest.yaml`` for ``env`` (some are per env)."""
    cfg = OmegaConf.merge(OmegaConf.load(SHALLOWEST_YAML), {"env": {"name": env}})
    return refine_options(OmegaConf.to_container(cfg.refine, resolve=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="*", default=RUNS, help="env:depth entries (lunarlander:2 is slow)")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    for name in ("generations", "episodes", "final-episodes", "population"):
        parser.add_argument(f"--{name}", type=int, default=None)
    parser.add_argument("--sigma", type=float, default=None)
    parser.add_argument("--max-seconds", type=float, default=None)
    parser.add_argument("--jsonl", default=None, help="append one JSON record per run to this file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    overrides = {k: getattr(args, k) for k in ("generations", "episodes", "final_episodes", "population",
                                                "sigma", "max_seconds") if getattr(args, k) is not None}
    print(f"seeds {args.seeds}; conf/experiment/shallowest.yaml with {overrides or 'no overrides'}; "
          f"{os.cpu_count()} CPU cores\n")
    header = ("| env | depth | seed | ITER test | ITER+R test | threshold | solved (ITER / ITER+R) | "
              "generations | ITER time | refine time |")
    print(header)
    print("|---" * (header.count("|") - 1) + "|")
    summary_rows = []
    for run in args.runs:
        env, depth = run.split(":")
        options = RefineOptions(**(asdict(shallowest_options(env)) | overrides))
        threshold = ENVS[env].reward_threshold
        oracle = load_oracle(env)
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            result = distill(oracle, env, depth=int(depth), seed=seed, refine=options, progress=False)
            wall = time.perf_counter() - t0
            s = result.summary()
            before, after = s["unrefined_test_return"], s["test_return_mean"]
            refine_time = s["wall_time"]["refinement"]
            generations = 0 if s["refine"] is None else s["refine"]["generations"]
            rows.append((before, after, wall - refine_time, refine_time))
            print(f"| {env} | {depth} | {seed} | {before:.1f} | {after:.1f} | {threshold:g} | "
                  f"{_yes(before >= threshold)} / {_yes(after >= threshold)} | {generations} | "
                  f"{wall - refine_time:.0f} s | {refine_time:.0f} s |", flush=True)
            if args.jsonl:
                with open(args.jsonl, "a") as f:
                    f.write(json.dumps({"env": env, "depth": int(depth), "seed": seed, "options": asdict(options),
                                        "unrefined_test_return": before, "test_return": after,
                                        "iter_time": wall - refine_time, "refine_time": refine_time,
                                        "refine": {k: v for k, v in (s["refine"] or {}).items() if k != "history"},
                                        }) + "\n")
        before = [r[0] for r in rows]
        after = [r[1] for r in rows]
        summary_rows.append((env, depth, statistics.fmean(before), min(before), statistics.fmean(after),
                             min(after), threshold, statistics.fmean(r[2] for r in rows),
                             statistics.fmean(r[3] for r in rows)))
    print("\nMean and worst over seeds (solved: the mean reaches the threshold)\n")
    print("| env | depth | ITER mean | ITER worst | ITER+R mean | ITER+R worst | threshold | solved ITER | "
          "solved ITER+R | ITER time | refine time |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for env, depth, bm, bw, am, aw, th, ti, tr in summary_rows:
        print(f"| {env} | {depth} | {bm:.1f} | {bw:.1f} | {am:.1f} | {aw:.1f} | {th:g} | {_yes(bm >= th)} | "
              f"{_yes(am >= th)} | {ti:.0f} s | {tr:.0f} s |")


def _yes(value: bool) -> str:
    return "yes" if value else "no"


if __name__ == "__main__":
    main()
