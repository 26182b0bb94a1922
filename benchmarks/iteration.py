"""Time one ITER iteration (fit / evaluate / label) and a whole ITER run, against the reference way.

Ours: ``torchrl_trees.distill`` with the paper's protocol (``conf/experiment/paper.yaml``: 20,000
oracle samples, 10 iterations of 1,000 relabelled states, 10 candidate trees x 100 episodes each,
100 test episodes), run in-process; the per-iteration times are the medians of its history (the
fit of 10 trees in one batch, one batched rollout of 10 x 100 episodes, the oracle labelling the
best tree's visited states), the whole run is ``result.times["total"]``.

Reference, measured in the same run (the paper's code does each step this way):

- fit: the 10 trees one after another, one tree per call, on one thread (``fit_opct(n_trees=1,
  kernel_threads=1)``, our compiled kernel; spyct itself is not on PyPI, and is slower: see
  ``benchmarks/opct_fit.py``), on the data set of the middle iteration;
- eval: a plain gymnasium loop, one env and one episode at a time, one tree call per step (the
  numpy node walk of ``benchmarks/evaluation.py``, the cheapest per-step call), with the run's
  returned tree. It runs ``--ref-episodes`` episodes and is scaled per env step to the steps of 10
  x 100 episodes of that tree (counted by our batched evaluation), printed as "scaled";
- label: the same batched oracle call as ours (counted once on both sides).

The reference whole run is (iterations + 1) x its iteration, without the final test.

A second reference, "paper-like", is the issue's and the paper's own way: spyct's fit times (one
tree per call; spyct is not on PyPI, so its per-tree medians measured earlier on this machine for
30,000 CartPole / Pendulum samples, ``benchmarks/opct_fit.py``'s ``SPYCT_MS``, interpolated in depth,
the mean of the two tables for the other envs: quoted, not measured in this run) and a gymnasium loop
calling the ``ObliqueTree`` module on each observation (``torch_tree_call``), measured here.

Run: ``.venv/bin/python benchmarks/iteration.py [--envs mountaincar pendulum] [--depth 2] [--quick]
[--backend envpool]``. ``--quick``: 2 iterations instead of 10. The full protocol took about 5 minutes for all seven envs
on 2 shared cores (LunarLander, stepped in gymnasium, most of it).
One torch thread throughout. On a shared machine every time is an upper bound.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluation import numpy_tree_call, plain_gym_loop, torch_tree_call
from opct_fit import SPYCT_MS

from torchrl_trees import distill, evaluate, load_oracle
from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors import IterOptions
from torchrl_trees.envs import ENVS, make_env
from torchrl_trees.fitting import fit_opct, tree_seeds
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.native.threads import available_cpus

ROOT = Path(__file__).resolve().parents[1]
#: the shallowest depth at which the paper's ITER + OPCT solves each env (its Table 2)
PAPER_DEPTHS = {"acrobot": 1, "cartpole": 1, "cartpole_swingup": 7, "lunarlander": 2, "mountaincar": 1,
                "mountaincar_continuous": 1, "pendulum": 5}


def fit_targets(data, spec) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Observations, targets and fit_opct's task arguments, as ``distill`` fits them."""
    obs = data["observation"]
    if spec.discrete:
        return obs, data["action"].reshape(-1), {"task": "classification", "n_classes": spec.n_actions}
    return obs, data["action"].reshape(obs.shape[0], -1), {"task": "regression"}


def reference_fit(obs, y, task_kwargs, depth: int, n_trees: int, seed: int) -> float:
    """Seconds to fit ``n_trees`` trees one after another, one thread."""
    t0 = time.perf_counter()
    for s in tree_seeds(seed, n_trees):
        fit_opct(obs, y, depth=depth, seed=[s], kernel_threads=1, **task_kwargs)
    return time.perf_counter() - t0


def spyct_seconds(name: str, depth: int) -> float:
    """spyct's quoted fit time of one tree (seconds), interpolated linearly in depth."""
    tables = [SPYCT_MS[name]] if name in SPYCT_MS else list(SPYCT_MS.values())
    values = []
    for table in tables:
        depths = sorted(table)
        d = min(max(depth, depths[0]), depths[-1])
        lo = max(k for k in depths if k <= d)
        hi = min(k for k in depths if k >= d)
        values.append(table[lo] if lo == hi else table[lo] + (table[hi] - table[lo]) * (d - lo) / (hi - lo))
    return statistics.fmean(values) / 1000


def our_eval_steps(tree: ObliqueTree, name: str, n_trees: int, episodes: int, backend: str) -> tuple[int, float, str]:
    """Env steps of ``n_trees`` copies of ``tree`` x ``episodes`` episodes, our evaluation's time, and
    the backend that ran it (``envpool`` only where this version of ``evaluate`` has it)."""
    policy = TreePolicy(ObliqueTree.stack([tree] * n_trees), make_env(name).action_spec)
    kwargs = {"episodes": episodes, "seed": 1, "record_observations": True, "progress": False}
    used = "auto"
    t0 = time.perf_counter()
    if backend != "auto":
        try:
            result = evaluate(policy, name, backend=backend, **kwargs)
            used = backend
        except (TypeError, ValueError, ImportError) as err:
            print(f"  ({name}: evaluate(backend={backend!r}) unavailable: {err}; using the default)")
            t0 = time.perf_counter()
            result = evaluate(policy, name, **kwargs)
    else:
        result = evaluate(policy, name, **kwargs)
    return int(result.lengths.sum()), time.perf_counter() - t0, used


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(PAPER_DEPTHS), choices=sorted(ENVS))
    parser.add_argument("--depth", type=int, default=None, help="one depth for every env (default: the paper's)")
    parser.add_argument("--quick", action="store_true", help="2 iterations instead of the paper's 10")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ref-episodes", type=int, default=10, help="episodes the reference loop runs")
    parser.add_argument("--backend", default="auto", help="LunarLander's evaluation backend (e.g. envpool)")
    parser.add_argument("--opct", nargs="*", default=[], metavar="KEY=VALUE",
                        help="OPCT hyperparameters for our fit, e.g. split_subsample=4000 score_tol=0.01 "
                             "(the reference fit keeps spyct's)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    tree_kwargs = {k: float(v) if "." in v or "e" in v else int(v) for k, v in (kv.split("=") for kv in args.opct)}
    paper = OmegaConf.to_container(OmegaConf.load(ROOT / "torchrl_trees" / "conf" / "experiment" / "paper.yaml"))
    samp = paper["sampler"]
    iterations = 2 if args.quick else samp["iterations"]
    n_trees, episodes = paper["tree"]["n_trees"], paper["eval_episodes"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cores {os.cpu_count()} (affinity {available_cpus()}), torch threads 1, load average {load:.1f}; "
          f"paper protocol: n_base {samp['n_base']}, n_samp {samp['n_samp']}, {iterations} iterations, "
          f"{n_trees} trees x {episodes} episodes; reference eval: {args.ref_episodes} episodes scaled per "
          f"env step; our OPCT options {tree_kwargs or 'spyct defaults'}; times in seconds (per iteration: "
          "medians over the run)")
    header = (f"{'env':<22} {'d':>2} | {'fit':>6} {'eval':>6} {'label':>6} {'ours/it':>7} | {'ref fit':>7} "
              f"{'ref eval':>8} {'ref/it':>7} | {'ratio':>6} | {'run':>6} {'ref run':>7} {'test R':>7} | "
              f"{'paper/it':>7} {'ratio':>6}")
    rows = []
    for name in args.envs:
        spec = ENVS[name]
        depth = args.depth or PAPER_DEPTHS[name]
        oracle = load_oracle(name)
        options = IterOptions(n_base=samp["n_base"], n_samp=samp["n_samp"], iterations=iterations)
        result = distill(oracle, name, sampler=options, depth=depth, n_trees=n_trees, eval_episodes=episodes,
                         test_episodes=paper["test_episodes"], final_episodes=paper["final_episodes"],
                         seed=args.seed, tree_kwargs=tree_kwargs, progress=False, num_threads=1,
                         backend=args.backend if name == "lunarlander" else "auto")
        hist = result.history
        fit = statistics.median(r.fit_time for r in hist)
        ev = statistics.median(r.eval_time for r in hist)
        label = statistics.median([r.label_time for r in hist if r.label_time > 0] or [0.0])
        ours = fit + ev + label
        mid = samp["n_base"] + (iterations // 2) * samp["n_samp"]
        obs, y, task_kwargs = fit_targets(result.dataset[:mid], spec)
        ref_fit = reference_fit(obs, y, task_kwargs, depth, n_trees, derive_seed(args.seed, "fit", 0))
        steps, t_direct, used = our_eval_steps(result.tree, name, n_trees, episodes,
                                               args.backend if name == "lunarlander" else "auto")
        t_loop, steps_loop, _ = plain_gym_loop(name, [result.tree], args.ref_episodes, numpy_tree_call,
                                               seed=args.seed)
        ref_eval = t_loop / steps_loop * steps
        ref = ref_fit + ref_eval + label
        t_torch, steps_torch, _ = plain_gym_loop(name, [result.tree], args.ref_episodes, torch_tree_call,
                                                 seed=args.seed)
        paper_ref = n_trees * spyct_seconds(name, depth) + t_torch / steps_torch * steps + label
        row = (f"{name:<22} {depth:>2} | {fit:6.3f} {ev:6.3f} {label:6.3f} {ours:7.3f} | {ref_fit:7.2f} "
               f"{ref_eval:8.2f} {ref:7.2f} | {ref / ours:5.1f}x | {result.times['total']:6.1f} "
               f"{(iterations + 1) * ref:7.1f} {result.test_return:7.1f} | {paper_ref:7.2f} "
               f"{paper_ref / ours:5.1f}x")
        extra = (f"  {name}: {steps} env steps per evaluation of the returned tree ({steps / t_direct:,.0f}/s "
                 f"batched, backend {used}, {t_direct:.3f} s) vs {steps_loop / t_loop:,.0f}/s in the plain loop "
                 f"({steps_loop} steps timed); fit data {mid} rows")
        print(row, flush=True)
        print(extra, flush=True)
        rows.append(row)
    print()
    print(header)
    print("-" * len(header))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
