"""Time one ITER iteration (fit / evaluate / label) and a whole ITER run, against the reference ways.

Ours: ``torchrl_trees.distill`` with the paper's protocol (``conf/experiment/paper.yaml``: 20,000
oracle samples, 1,000 relabelled states per iteration, 10 candidate trees x 100 episodes each),
run in-process; the per-iteration times are the medians of its history (the fit of 10 trees in one
batch, one batched rollout of 10 x 100 episodes, the oracle labelling the best tree's visited
states); the whole run is the base data plus every iteration, without the final test (whose
episodes the references do not run).

Two references, both measured in the same run as ours:

- strict: the same steps done one at a time with this library's fastest pieces: the 10 trees fitted
  one after another with our compiled kernel on one thread (``fit_opct(seed=[s],
  kernel_threads=1)``) on the data set of the middle iteration, and a plain gymnasium loop, one
  env and one episode at a time, walking the run's returned tree in numpy at each step (the
  cheapest per-step call, ``benchmarks/evaluation.py``). It runs ``--ref-episodes`` episodes and is
  scaled per env step to the steps of 10 x 100 episodes of that tree (counted by our batched
  evaluation); the labelling is ours (counted once on both sides).
- spyct (the paper's own way): a whole ITER run of its own with the same oracle, iterations and
  protocol, done as the paper's code does it (``benchmarks/reference/paper_loop.py``): spyct 1.0's
  OPCT (``spyct.Model(max_depth=d, num_trees=1)``, spyct's defaults otherwise) fitted 10 times per
  iteration, each tree evaluated in gymnasium with one ``predict`` per step, the base data
  collected with one oracle call per step. Its per-iteration time is the medians of its own
  iterations, its whole run the base data plus every iteration. spyct is built from source by
  ``benchmarks/reference/build_spyct.py``; where it cannot be imported (or with ``--no-spyct``)
  its columns say "not measured". ``--spyct-episodes N`` runs N episodes per candidate instead of
  100 and scales its evaluation time by 100 / N (marked ``~``).

Run: ``.venv/bin/python benchmarks/iteration.py [--envs mountaincar pendulum] [--depth 2]
[--iterations 2] [--backend envpool]``. ``--iterations`` (default: the paper's 10; ``--quick``: 2)
sets the iterations of both our run and the spyct run. The spyct run dominates the time: about
(iterations + 1) x 1,000 episodes in gymnasium at one ``predict`` per step (CartPole-SwingUp's
1,000-step episodes the most).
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
from evaluation import numpy_tree_call, plain_gym_loop
from reference.paper_loop import DEFAULT_LIB, PaperRun, load_spyct, paper_iter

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
NOT_MEASURED = "not measured"
HEADER = (f"{'env':<22} {'d':>2} | {'fit':>6} {'eval':>6} {'label':>6} {'ours/it':>7} | {'strict':>7} "
          f"{'ratio':>6} | {'spyct fit':>9} {'eval':>7} {'label':>6} {'spyct/it':>8} {'ratio':>6} | "
          f"{'run':>6} {'spyct run':>9} {'ratio':>6} | {'sel R':>7} {'spyct R':>7}")
#: the width of the spyct columns between "ratio |" and "| run", and of the spyct run + ratio
_SPYCT_IT_WIDTH = len(f"{0:9.2f} {0:7.2f} {0:6.3f} {0:8.2f} {0:5.1f}x")
_SPYCT_RUN_WIDTH = len(f"{0:9.1f} {0:5.1f}x")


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


def spyct_times(paper: PaperRun, scale: float) -> tuple[float, float, float, float, float]:
    """fit, evaluation (times ``scale``), labelling, per iteration, whole run of the spyct run."""
    ev = paper.eval * scale
    evals = sum(r.eval_time for r in paper.rounds)
    run = paper.total + evals * (scale - 1)
    return paper.fit, ev, paper.label, paper.fit + ev + paper.label, run


def format_row(name: str, depth: int, ours: dict, strict: float, paper: PaperRun | None,
               scale: float = 1.0) -> str:
    """One table row; ``paper`` None: the spyct columns say "not measured". ``ours``: ``fit``,
    ``eval``, ``label``, ``it`` (their sum), ``run`` (whole run) and ``sel`` (the returned tree's
    selection return, as the spyct run's best candidate's)."""
    it = ours["it"]
    head = (f"{name:<22} {depth:>2} | {ours['fit']:6.3f} {ours['eval']:6.3f} {ours['label']:6.3f} {it:7.3f} | "
            f"{strict:7.2f} {strict / it:5.1f}x | ")
    if paper is None:
        return (head + f"{NOT_MEASURED:<{_SPYCT_IT_WIDTH}} | {ours['run']:6.1f} {NOT_MEASURED:<{_SPYCT_RUN_WIDTH}} | "
                f"{ours['sel']:7.1f} {'':>7}")
    fit, ev, label, per_it, run = spyct_times(paper, scale)
    mark = "~" if scale != 1.0 else " "
    return (head + f"{fit:9.2f} {ev:6.2f}{mark} {label:6.3f} {per_it:8.2f} {per_it / it:5.1f}x | "
            f"{ours['run']:6.1f} {run:9.1f} {run / ours['run']:5.1f}x | {ours['sel']:7.1f} {paper.best_return:7.1f}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(PAPER_DEPTHS), choices=sorted(ENVS))
    parser.add_argument("--depth", type=int, default=None, help="one depth for every env (default: the paper's)")
    parser.add_argument("--iterations", type=int, default=None,
                        help="ITER iterations of both runs (default: the paper's 10)")
    parser.add_argument("--quick", action="store_true", help="2 iterations (as --iterations 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ref-episodes", type=int, default=10, help="episodes the strict reference's loop runs")
    parser.add_argument("--spyct-episodes", type=int, default=None,
                        help="episodes per candidate in the spyct run (default: the paper's 100; fewer are "
                             "scaled to 100 and marked ~)")
    parser.add_argument("--spyct-lib", type=Path, default=DEFAULT_LIB,
                        help="folder holding the spyct build (default: build_spyct.py's)")
    parser.add_argument("--no-spyct", action="store_true", help="skip the spyct run (its columns: not measured)")
    parser.add_argument("--backend", default="auto", help="LunarLander's evaluation backend (e.g. envpool)")
    parser.add_argument("--opct", nargs="*", default=[], metavar="KEY=VALUE",
                        help="OPCT hyperparameters for our fit, e.g. split_subsample=4000 score_tol=0.01 "
                             "(the references keep spyct's)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    tree_kwargs = {k: float(v) if "." in v or "e" in v else int(v) for k, v in (kv.split("=") for kv in args.opct)}
    paper = OmegaConf.to_container(OmegaConf.load(ROOT / "torchrl_trees" / "conf" / "experiment" / "paper.yaml"))
    samp = paper["sampler"]
    iterations = args.iterations if args.iterations is not None else 2 if args.quick else samp["iterations"]
    n_trees, episodes = paper["tree"]["n_trees"], paper["eval_episodes"]
    spyct_episodes = args.spyct_episodes or episodes
    scale = episodes / spyct_episodes
    spyct, spyct_about = (None, "--no-spyct") if args.no_spyct else load_spyct(args.spyct_lib)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cores {os.cpu_count()} (affinity {available_cpus()}), torch threads 1, load average {load:.1f}; "
          f"paper protocol: n_base {samp['n_base']}, n_samp {samp['n_samp']}, {iterations} iterations, "
          f"{n_trees} trees x {episodes} episodes; strict reference eval: {args.ref_episodes} episodes scaled per "
          f"env step; our OPCT options {tree_kwargs or 'spyct defaults'}; times in seconds (per iteration: "
          "medians over the run; whole runs without the final test)")
    if spyct is None:
        print(f"spyct reference: {NOT_MEASURED} ({spyct_about})")
    else:
        print(f"spyct reference: {spyct_about}; {spyct_episodes} episodes per candidate"
              + (f", evaluation scaled x{scale:g} (~)" if scale != 1.0 else ""))
    rows = []
    for name in args.envs:
        spec = ENVS[name]
        depth = args.depth or PAPER_DEPTHS[name]
        oracle = load_oracle(name)
        backend = args.backend if name == "lunarlander" else "auto"
        options = IterOptions(n_base=samp["n_base"], n_samp=samp["n_samp"], iterations=iterations)
        result = distill(oracle, name, sampler=options, depth=depth, n_trees=n_trees, eval_episodes=episodes,
                         test_episodes=paper["test_episodes"], final_episodes=paper["final_episodes"],
                         seed=args.seed, tree_kwargs=tree_kwargs, progress=False, num_threads=1, backend=backend)
        hist = result.history
        fit = statistics.median(r.fit_time for r in hist)
        ev = statistics.median(r.eval_time for r in hist)
        label = statistics.median([r.label_time for r in hist if r.label_time > 0] or [0.0])
        # base data + every iteration, without the final test (labelling includes the base data)
        run = result.times["fitting"] + sum(r.eval_time for r in hist) + result.times["labelling"]
        ours = {"fit": fit, "eval": ev, "label": label, "it": fit + ev + label, "run": run,
                "sel": result.selection_return}
        mid = samp["n_base"] + (iterations // 2) * samp["n_samp"]
        obs, y, task_kwargs = fit_targets(result.dataset[:mid], spec)
        ref_fit = reference_fit(obs, y, task_kwargs, depth, n_trees, derive_seed(args.seed, "fit", 0))
        steps, t_direct, used = our_eval_steps(result.tree, name, n_trees, episodes, backend)
        t_loop, steps_loop, _ = plain_gym_loop(name, [result.tree], args.ref_episodes, numpy_tree_call,
                                               seed=args.seed)
        strict = ref_fit + t_loop / steps_loop * steps + label
        paper_run = None
        if spyct is not None:
            paper_run = paper_iter(spyct, oracle, name, depth=depth, n_base=samp["n_base"], n_samp=samp["n_samp"],
                                   iterations=iterations, n_trees=n_trees, n_episodes=spyct_episodes, seed=args.seed)
        row = format_row(name, depth, ours, strict, paper_run, scale)
        our_steps = result.env_steps["evaluation"] / len(hist)
        extra = (f"  {name}: ours: test return {result.test_return:.1f}, {our_steps:,.0f} env steps per iteration ({result.env_steps['sampling']:,} for the "
                 f"base data); strict: {steps} steps per evaluation of the returned tree ({steps / t_direct:,.0f}/s "
                 f"batched, backend {used}) vs {steps_loop / t_loop:,.0f}/s in the numpy-walk loop, fit data {mid} rows")
        if paper_run is not None:
            evals = sum(r.eval_time for r in paper_run.rounds)
            extra += (f"; spyct: {paper_run.steps_per_round:,.0f} env steps per iteration "
                      f"({sum(r.env_steps for r in paper_run.rounds) / evals:,.0f}/s with one predict per step), "
                      f"base data {paper_run.sampling_steps:,} steps in {paper_run.sampling_time:.1f} s "
                      f"(one oracle call per step), best candidate per iteration "
                      f"{', '.join(f'{r.best_return:.1f}' for r in paper_run.rounds)}")
        print(row, flush=True)
        print(extra, flush=True)
        rows.append(row)
    print()
    print(HEADER)
    print("-" * len(HEADER))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
