"""Faster OPCT fits against spyct's rule, in whole ITER runs: fit time, accuracy and test return, per seed.

    python benchmarks/fit_variants.py                                  # the seven envs, seeds 0-4
    python benchmarks/fit_variants.py --envs pendulum --seeds 0 1 --variants score_tol=0.01

Each run is ``distill`` with the paper's protocol (``conf/experiment/paper.yaml``: 20,000 oracle
samples, 10 iterations of 1,000, 10 candidates x 100 episodes, 100 test episodes) at the env's
paper depth (the shallowest at which the paper's ITER + OPCT solves it), once with spyct's fitter
settings (the default: every node runs Adam until spyct's ``tol`` rule, in practice all 100
iterations) and once per variant (``KEY=VALUE[,KEY=VALUE]`` of ``fit_opct``'s hyperparameters, e.g.
``score_tol=0.01``: stop a node whose soft-split score has not risen by 1 % in 5 iterations;
``direction_tol=1e-4``: stop a node once 5 steps in a row each turned its hyperplane by less than
that; ``warm_start=true``: each refit starts from the last iteration's splits).
Both runs of a seed draw the same base data and episodes; only the fit differs. Reported per env:

- fit: the run's total fit time (10 candidates x 11 iterations), mean over seeds, and the ratio;
- accuracy (classification) or R² (regression) of the returned tree on the run's final data set;
- test return: mean over seeds, and the paired difference variant - default with its standard
  error over seeds (within ~2 standard errors of 0: within noise); solved seeds.

Times are wall clock on one torch thread and one kernel thread; on a shared machine they are upper
bounds, and the two variants of a seed run back to back so that they share the load.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import statistics
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from iteration import PAPER_DEPTHS, fit_targets

from torchrl_trees import distill, load_oracle
from torchrl_trees.collectors import IterOptions
from torchrl_trees.envs import ENVS

ROOT = Path(__file__).resolve().parents[1]


def parse_value(v: str):
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return float(v) if "." in v or "e" in v else int(v)


def parse_variant(text: str) -> dict:
    """``"warm_start=true,direction_tol=1e-4"`` -> distill's ``tree_kwargs``."""
    return {k: parse_value(v) for k, v in (kv.split("=") for kv in text.split(","))}


def score(tree, data, spec) -> float:
    """The returned tree's accuracy (discrete actions) or R² (continuous) on ``data``."""
    obs, y, _ = fit_targets(data, spec)
    with torch.no_grad():
        out = tree(obs)
    if spec.discrete:
        return float((out.argmax(-1) == y).double().mean())
    y = y.double()
    return float(1 - ((out.double() - y) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(PAPER_DEPTHS), choices=sorted(ENVS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--variants", nargs="+", default=["score_tol=0.01"])
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    paper = OmegaConf.to_container(OmegaConf.load(ROOT / "torchrl_trees" / "conf" / "experiment" / "paper.yaml"))
    samp = paper["sampler"]
    variants = {"spyct": {}, **{v: parse_variant(v) for v in args.variants}}
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; paper protocol, seeds {args.seeds}; "
          f"variants {list(variants)}", flush=True)
    rows = []
    for name in args.envs:
        spec, depth, oracle = ENVS[name], PAPER_DEPTHS[name], load_oracle(name)
        per = {v: {"fit": [], "score": [], "test": [], "solved": 0} for v in variants}
        for seed in args.seeds:
            for label, kwargs in variants.items():
                result = distill(oracle, name, sampler=IterOptions(n_base=samp["n_base"], n_samp=samp["n_samp"],
                                                                    iterations=samp["iterations"]),
                                 depth=depth, n_trees=paper["tree"]["n_trees"], eval_episodes=paper["eval_episodes"],
                                 test_episodes=paper["test_episodes"], final_episodes=paper["final_episodes"],
                                 evaluate_oracle=False, seed=seed, tree_kwargs={**kwargs, "kernel_threads": 1},
                                 progress=False, num_threads=1)
                p = per[label]
                p["fit"].append(result.times["fitting"])
                p["score"].append(score(result.tree, result.dataset, spec))
                p["test"].append(result.test_return)
                p["solved"] += result.test_return >= spec.reward_threshold
                print(f"  {name} seed {seed} {label}: fit {result.times['fitting']:.2f} s, score {p['score'][-1]:.4f}, "
                      f"test {result.test_return:.1f}", flush=True)
        base = per["spyct"]
        for label in variants:
            p = per[label]
            diffs = [a - b for a, b in zip(p["test"], base["test"], strict=True)]
            se = statistics.stdev(diffs) / math.sqrt(len(diffs)) if len(diffs) > 1 else float("nan")
            rows.append(f"| {name} | {depth} | {label} | {statistics.fmean(p['fit']):.2f} s | "
                        f"{statistics.fmean(base['fit']) / statistics.fmean(p['fit']):.2f}x | "
                        f"{statistics.fmean(p['score']):.4f} | {statistics.fmean(p['test']):.1f} | "
                        f"{statistics.fmean(diffs):+.1f} ± {se:.1f} | {p['solved']}/{len(args.seeds)} |")
        print("\n".join(rows[-len(variants):]), flush=True)
    print("\n| env | depth | fit | fit time / run | speed-up | accuracy / R² | test return | paired diff ± s.e. | "
          "solved |\n|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
