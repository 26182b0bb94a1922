"""The distillation loop: Algorithm 1 of the paper (ITER), with EPS and BB as its ``I_max = 0`` cases.

Every iteration fits ``n_trees`` candidate trees in one batched fit, evaluates them in one batched
rollout (``n_trees × eval_episodes`` environments), keeps the best by mean return, and, for ITER, adds
``n_samp`` observations that the best tree so far visited, relabelled by the oracle. The overall best
tree is then evaluated on ``test_episodes`` fresh episodes whose seeds were never used for selection:
the selection return is biased upward (it is the maximum over all candidates), the test return is not.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_trees._io import atomic_write
from torchrl_trees._threads import torch_threads
from torchrl_trees.collectors import (
    SAMPLERS,
    BoundingBoxSampler,
    EpisodeSampler,
    IterativeSampler,
    make_dataset_buffer,
)
from torchrl_trees.envs import get_spec, make_env
from torchrl_trees.evaluation import evaluate
from torchrl_trees.fitting import fit_cart, fit_opct
from torchrl_trees.modules import ObliqueTree, TreePolicy

__all__ = ["TREE_KINDS", "DistillResult", "IterationRecord", "check_positive", "derive_seed", "distill"]

logger = logging.getLogger(__name__)

TREE_KINDS = {"opct": fit_opct, "cart": fit_cart}


def derive_seed(seed: int, *purpose: object) -> int:
    """A reproducible 31-bit seed for one purpose of a run (``derive_seed(0, "test")``).

    Distinct purposes give independent streams, so selection and test episodes never share seeds.
    """
    digest = hashlib.blake2b(repr((int(seed), *purpose)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % (2**31 - 1)


@dataclass
class IterationRecord:
    """What one iteration did: candidate returns, the best of it and so far, dataset size, times."""

    iteration: int
    candidate_returns: list[float]
    best_return: float
    best_so_far_return: float
    dataset_size: int
    fit_time: float
    eval_time: float
    label_time: float


@dataclass
class DistillResult:
    """The outcome of :func:`distill`.

    Attributes:
        tree: the overall best tree (a single tree, no ensemble dimension).
        selection_return: its mean return on the episodes it was selected on (biased upward): the
            re-selection episodes with ``final_episodes > 0``, else its iteration's evaluation.
        test_returns: its returns on ``test_episodes`` fresh episodes, ``[test_episodes]``.
        oracle_returns: the oracle's returns on the same test episodes (``None`` if not measured).
        history: one :class:`IterationRecord` per iteration.
        dataset: the final dataset (``"observation"``, ``"action"``, ``"iteration"``).
        oracle_queries: observations the oracle labelled (collection included).
        times: wall time in seconds split into ``fitting``, ``evaluation``, ``labelling``, ``total``.
        config: the arguments of the run.
    """

    tree: ObliqueTree
    selection_return: float
    test_returns: torch.Tensor
    oracle_returns: torch.Tensor | None
    history: list[IterationRecord]
    dataset: TensorDict
    oracle_queries: int
    times: dict[str, float]
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def test_return(self) -> float:
        return float(self.test_returns.mean())

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary of the run (what ``summary.json`` holds)."""
        spec = get_spec(self.config["env"])
        oracle = self.oracle_returns
        return {
            "env": spec.name,
            "sampler": self.config["sampler"],
            "tree": self.config["tree"],
            "depth": self.config["depth"],
            "seed": self.config["seed"],
            "reward_threshold": spec.reward_threshold,
            "oracle_return": None if oracle is None else float(oracle.mean()),
            "oracle_return_std": None if oracle is None else float(oracle.std()),
            "selection_return": self.selection_return,
            "test_return_mean": self.test_return,
            "test_return_std": float(self.test_returns.std()),
            "test_episodes": int(self.test_returns.numel()),
            "solved": self.test_return >= spec.reward_threshold,
            "dataset_size": int(self.dataset.numel()),
            "oracle_queries": int(self.oracle_queries),
            "n_parameters": int(self.tree.n_parameters()),
            "wall_time": dict(self.times),
            "history": [asdict(h) for h in self.history],
            "config": self.config,
        }

    def save(self, directory: str | os.PathLike) -> dict[str, Path]:
        """Write ``tree.pt``, ``tree.txt`` and ``summary.json`` into ``directory``, each atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        paths = {
            "tree": directory / "tree.pt",
            "rules": directory / "tree.txt",
            "summary": directory / "summary.json",
        }
        self.tree.save(paths["tree"])
        rules, summary = self.tree.to_text() + "\n", json.dumps(self.summary(), indent=2) + "\n"
        atomic_write(paths["rules"], lambda f: f.write(rules), binary=False)
        atomic_write(paths["summary"], lambda f: f.write(summary), binary=False)
        return paths


def check_positive(**values: int) -> None:
    """Raise ``ValueError`` naming the first value that is not an integer >= 1."""
    for name, value in values.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def _log_scalars(logger_, scalars: dict[str, float], step: int) -> None:
    if logger_ is not None:
        for name, value in scalars.items():
            logger_.log_scalar(name, float(value), step=step)


def _log_text(logger_, name: str, text: str) -> None:
    if logger_ is None:
        return
    experiment = getattr(logger_, "experiment", None)
    if hasattr(experiment, "add_text"):  # TensorBoard: a monospace block keeps the indentation
        experiment.add_text(name, "    " + text.replace("\n", "\n    "))
        experiment.flush()
    elif hasattr(logger_, "log_str"):
        logger_.log_str(name, text)


def distill(
    oracle: TensorDictModuleBase,
    env: str,
    *,
    sampler: str = "iter",
    tree: str = "opct",
    depth: int = 5,
    n_trees: int = 10,
    n_base: int = 20_000,
    n_samp: int = 1_000,
    iterations: int = 10,
    n_samples: int = 30_000,
    eval_episodes: int = 100,
    test_episodes: int = 100,
    final_episodes: int = 100,
    only_disagreements: bool = False,
    bb_iqr_factor: float = 1.5,
    evaluate_oracle: bool = True,
    seed: int = 0,
    tree_kwargs: dict[str, Any] | None = None,
    logger_=None,
    progress: bool = True,
    num_threads: int | None = 1,
) -> DistillResult:
    """Distil ``oracle`` into an oblique (OPCT) or axis-parallel (CART) tree of depth ``depth``.

    Args:
        oracle: deterministic TorchRL actor for ``env`` (``"observation"`` -> ``"action"``).
        env: short environment name (a key of :data:`torchrl_trees.envs.ENVS`).
        sampler: ``"iter"`` (Algorithm 1), ``"eps"`` (oracle episodes) or ``"bb"`` (bounding box).
        tree: ``"opct"`` or ``"cart"``.
        depth: tree depth ``d``.
        n_trees: candidate trees per iteration (``T_max``), fitted and evaluated as one batch.
        n_base: ITER's initial oracle-episode samples (``n_b``).
        n_samp: ITER's samples added per iteration.
        iterations: ITER's ``I_max`` (iterations ``0 .. I_max``); EPS and BB run one iteration.
        n_samples: EPS/BB dataset size (``n_s``).
        eval_episodes: episodes per candidate for selection (``n_eps``).
        test_episodes: fresh episodes for the final, unbiased test of the returned tree.
        final_episodes: re-select the returned tree among the best candidates of each iteration on
            this many fresh episodes (``0``: Algorithm 1's pick, the running maximum over all
            candidates, which favours the luckiest). Not part of the paper; on pendulum at depth 5
            it lifted the mean test return over 5 seeds from -188 to -169.
        only_disagreements: ITER variant that adds only samples where tree and oracle disagree.
        bb_iqr_factor: BB's box widening (``1.5`` IQR).
        evaluate_oracle: also measure the oracle on the test episodes (for the summary).
        seed: makes the run reproducible (same arguments and seed -> same tree).
        tree_kwargs: extra hyperparameters for the fitter (e.g. OPCT's ``C``, ``max_iter``).
        logger_: an optional ``torchrl.record.loggers`` logger for per-iteration scalars.
        progress: show a progress bar over iterations.
        num_threads: torch intra-op threads during the run (restored afterwards; ``None``: leave
            as is). The work is many small tensor ops, for which one thread is fastest.

    Returns:
        A :class:`DistillResult`.

    Example:
        >>> from torchrl_trees.oracles import load_oracle
        >>> result = distill(load_oracle("pendulum"), "pendulum", depth=5)   # doctest: +SKIP
        >>> print(result.tree.to_text())                                      # doctest: +SKIP
    """
    with torch_threads(num_threads):
        return _distill(
            oracle, env, sampler=sampler, tree=tree, depth=depth, n_trees=n_trees, n_base=n_base,
            n_samp=n_samp, iterations=iterations, n_samples=n_samples, eval_episodes=eval_episodes,
            test_episodes=test_episodes, final_episodes=final_episodes,
            only_disagreements=only_disagreements,
            bb_iqr_factor=bb_iqr_factor, evaluate_oracle=evaluate_oracle, seed=seed,
            tree_kwargs=tree_kwargs, logger_=logger_, progress=progress,
        )


def _distill(
    oracle, env, *, sampler, tree, depth, n_trees, n_base, n_samp, iterations, n_samples, eval_episodes,
    test_episodes, final_episodes, only_disagreements, bb_iqr_factor, evaluate_oracle, seed, tree_kwargs, logger_, progress,
) -> DistillResult:
    spec = get_spec(env)
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r}; valid samplers are: {', '.join(SAMPLERS)}")
    if tree not in TREE_KINDS:
        raise ValueError(f"unknown tree kind {tree!r}; valid kinds are: {', '.join(TREE_KINDS)}")
    check_positive(depth=depth, n_trees=n_trees, eval_episodes=eval_episodes, test_episodes=test_episodes)
    if not isinstance(final_episodes, int) or isinstance(final_episodes, bool) or final_episodes < 0:
        raise ValueError(f"final_episodes must be an integer >= 0, got {final_episodes!r}")
    if sampler == "iter":
        check_positive(n_base=n_base, n_samp=n_samp)
        if not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
        available = eval_episodes * spec.max_episode_steps
        if n_samp > available:
            raise ValueError(
                f"n_samp={n_samp} exceeds the observations one evaluation can yield "
                f"({eval_episodes} episodes x {spec.max_episode_steps} steps = {available}); "
                "lower n_samp or raise eval_episodes"
            )
    else:
        check_positive(n_samples=n_samples)
        iterations = 0
    fit = TREE_KINDS[tree]
    tree_kwargs = dict(tree_kwargs or {})
    config = {
        "env": spec.name, "sampler": sampler, "tree": tree, "depth": depth, "n_trees": n_trees,
        "n_base": n_base, "n_samp": n_samp, "iterations": iterations, "n_samples": n_samples,
        "eval_episodes": eval_episodes, "test_episodes": test_episodes, "final_episodes": final_episodes,
        "only_disagreements": only_disagreements, "bb_iqr_factor": bb_iqr_factor, "seed": seed,
        "tree_kwargs": tree_kwargs,
    }
    action_spec = make_env(spec.name).action_spec
    times = {"fitting": 0.0, "evaluation": 0.0, "labelling": 0.0}
    start = time.perf_counter()

    # ---- initial data (line 1 of Algorithm 1; all of EPS and BB)
    n_initial = n_base if sampler == "iter" else n_samples
    buffer = make_dataset_buffer(n_initial + iterations * n_samp)
    t0 = time.perf_counter()
    if sampler == "bb":
        initial = BoundingBoxSampler(
            oracle, spec.name, n_samples=n_samples, iqr_factor=bb_iqr_factor,
            seed=derive_seed(seed, "initial"), replay_buffer=buffer,
        )
    else:
        initial = EpisodeSampler(
            oracle, spec.name, n_samples=n_initial, seed=derive_seed(seed, "initial"),
            replay_buffer=buffer,
        )
    for _ in initial:
        pass
    oracle_queries = initial.oracle_queries
    times["labelling"] += time.perf_counter() - t0
    iter_sampler = IterativeSampler(
        oracle, n_samp=n_samp, only_disagreements=only_disagreements,
        seed=derive_seed(seed, "choice"), replay_buffer=buffer,
    ) if sampler == "iter" else None

    # ---- iterations 0 .. I_max
    best: tuple[float, ObliqueTree, torch.Tensor | None] | None = None
    finalists: list[ObliqueTree] = []  # the best candidate of every iteration
    history: list[IterationRecord] = []
    bar = _progress(range(iterations + 1), progress, f"{sampler.upper()} {tree.upper()} d={depth} {spec.name}")
    for i in bar:
        data = buffer[:]
        t0 = time.perf_counter()
        candidates = _fit(fit, data, spec, depth=depth, n_trees=n_trees, seed=derive_seed(seed, "fit", i),
                          **tree_kwargs)
        fit_time = time.perf_counter() - t0
        t0 = time.perf_counter()
        evaluation = evaluate(
            TreePolicy(candidates, action_spec), spec.name, episodes=eval_episodes,
            seed=derive_seed(seed, "select", i), record_observations=sampler == "iter",
            progress=False,
        )
        eval_time = time.perf_counter() - t0
        returns = evaluation.returns.double().mean(-1)  # [T]
        j = int(returns.argmax())
        finalists.append(candidates[j])
        if best is None or returns[j] > best[0]:
            visited = evaluation.member_observations(j) if sampler == "iter" else None
            best = (float(returns[j]), candidates[j], visited)
        label_time = 0.0
        if iter_sampler is not None and i < iterations:
            t0 = time.perf_counter()
            iter_sampler.update_policy(TreePolicy(best[1], action_spec), best[2], iteration=i + 1)
            next(iter(iter_sampler))
            label_time = time.perf_counter() - t0
        times["fitting"] += fit_time
        times["evaluation"] += eval_time
        times["labelling"] += label_time
        record = IterationRecord(
            iteration=i, candidate_returns=[float(r) for r in returns], best_return=float(returns[j]),
            best_so_far_return=best[0], dataset_size=data.numel(), fit_time=fit_time,
            eval_time=eval_time, label_time=label_time,
        )
        history.append(record)
        _log_scalars(logger_, {
            "return/best_of_iteration": record.best_return,
            "return/best_so_far": record.best_so_far_return,
            "return/candidates_mean": float(returns.mean()),
            "dataset/size": record.dataset_size,
            "time/fit": fit_time, "time/eval": eval_time, "time/label": label_time,
        }, step=i)
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(best=f"{record.best_so_far_return:.1f}", data=str(record.dataset_size))
        logger.info("iteration %d: best %.2f, best so far %.2f, dataset %d",
                    i, record.best_return, record.best_so_far_return, record.dataset_size)
    if iter_sampler is not None:
        oracle_queries += iter_sampler.oracle_queries

    # ---- unbiased test of the returned tree (and of the oracle on the same episodes)
    selection_return, best_tree, _ = best
    if final_episodes and len(finalists) > 1:
        # Re-select among the iterations' winners on fresh episodes: the winner of the running max
        # over all candidates is the luckiest as much as the best (the winner's curse).
        t0 = time.perf_counter()
        final = evaluate(TreePolicy(ObliqueTree.stack(finalists), action_spec), spec.name,
                         episodes=final_episodes, seed=derive_seed(seed, "final"),
                         record_observations=False, progress=False)
        k = int(final.returns.double().mean(-1).argmax())
        best_tree, selection_return = finalists[k], float(final.returns[k].double().mean())
        times["evaluation"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    test_seed = derive_seed(seed, "test")
    test = evaluate(TreePolicy(best_tree, action_spec), spec.name, episodes=test_episodes,
                    seed=test_seed, record_observations=False, progress=progress)
    oracle_returns = None
    if evaluate_oracle:
        oracle_returns = evaluate(oracle, spec.name, episodes=test_episodes, seed=test_seed,
                                  record_observations=False, progress=progress).returns.reshape(-1)
    times["evaluation"] += time.perf_counter() - t0
    times["total"] = time.perf_counter() - start
    result = DistillResult(
        tree=best_tree, selection_return=selection_return, test_returns=test.returns.reshape(-1),
        oracle_returns=oracle_returns, history=history, dataset=buffer[:], oracle_queries=oracle_queries,
        times=times, config=config,
    )
    _log_scalars(logger_, {"test/return_mean": result.test_return,
                           "test/return_std": float(result.test_returns.std())}, step=iterations)
    _log_text(logger_, "tree/rules", best_tree.to_text())
    return result


def _fit(fit, data: TensorDict, spec, *, depth: int, n_trees: int, seed: int, **kwargs) -> ObliqueTree:
    obs = data["observation"]
    kwargs.update(feature_names=spec.observation_names, action_names=spec.action_names)
    if spec.discrete:
        return fit(obs, data["action"].reshape(-1), depth=depth, n_trees=n_trees, task="classification",
                   n_classes=spec.n_actions, seed=seed, **kwargs)
    return fit(obs, data["action"].reshape(obs.shape[0], -1), depth=depth, n_trees=n_trees,
               task="regression", seed=seed, **kwargs)


def _progress(iterable, enabled: bool, desc: str):
    if not enabled:
        return iterable
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, unit="it", leave=True, dynamic_ncols=True)

