"""The distillation loop: Algorithm 1 of the paper (ITER), with EPS and BB as its ``I_max = 0`` cases.

Every iteration fits ``n_trees`` candidate trees in one batched fit, evaluates them in one batched
rollout (``n_trees × eval_episodes`` environments), keeps the best by mean return, and, for ITER, adds
``n_samp`` observations that the best tree so far visited, relabelled by the oracle. The overall best
tree is then evaluated on ``test_episodes`` fresh episodes whose seeds were never used for selection:
the selection return is biased upward (it is the maximum over all candidates), the test return is not.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors import (
    BBOptions,
    EpsOptions,
    IterOptions,
    SamplerOptions,
    fidelity,
    fidelity_text,
    make_dataset_buffer,
    sampler_options,
)
from torchrl_trees.collectors.options import check_bool, check_int, check_positive
from torchrl_trees.envs import EnvSpec, get_spec
from torchrl_trees.fitting import fit_cart, fit_linear, fit_opct
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.native.threads import torch_threads
from torchrl_trees.refine import (
    RefineOptions,
    RefineResult,
    RunArguments,
    SearchingArguments,
    _refine,
    free_parameters,
    refine_options,
)
from torchrl_trees.rollout import episodes_backend, evaluate
from torchrl_trees.rollout.loop import progress_bar
from torchrl_trees.rundir import RunDir

__all__ = [
    "MAX_DEPTH",
    "TREE_KINDS",
    "BBOptions",
    "DistillArguments",
    "DistillResult",
    "EpsOptions",
    "IterOptions",
    "IterationRecord",
    "RefineOptions",
    "RunArguments",
    "check_positive",
    "derive_seed",
    "distill",
    "json_ready",
    "oracle_training_frames",
]

logger = logging.getLogger(__name__)

TREE_KINDS = {"opct": fit_opct, "cart": fit_cart, "linear": fit_linear}


@dataclass
class IterationRecord:
    """What one iteration did: candidate returns, the best of it and so far, dataset size, the
    samples it added to the dataset after its evaluation (ITER; fewer than ``n_samp`` when the best
    tree's evaluation episodes visited fewer states), times."""

    iteration: int
    candidate_returns: list[float]
    best_return: float
    best_so_far_return: float
    dataset_size: int
    samples_added: int
    fit_time: float
    eval_time: float
    label_time: float


@dataclass
class DistillResult:
    """The outcome of :func:`distill`.

    Attributes:
        tree: the overall best tree (a single tree, no ensemble dimension), refined with ``refine``.
        selection_return: its mean return on the episodes it was selected on (biased upward): the
            re-selection episodes with ``final_episodes > 0``, else its iteration's evaluation;
            with ``refine``, refinement's final re-selection episodes.
        test_returns: its returns on ``test_episodes`` fresh episodes, ``[test_episodes]``.
        oracle_returns: the oracle's returns on the same test episodes (``None`` if not measured).
        history: one :class:`IterationRecord` per iteration.
        dataset: the final dataset (``"observation"``, ``"action"``, ``"iteration"``; ``None`` for a
            search without an oracle, :func:`torchrl_trees.direct.search`).
        oracle_queries: observations the oracle labelled (collection included; ``None`` without one).
        times: wall time in seconds split into ``fitting``, ``evaluation``, ``labelling``, ``total``
            (and ``refinement`` with ``refine``).
        config: the arguments of the run.
        env_spec: the env's :class:`~torchrl_trees.envs.EnvSpec` (``None``: the registry entry
            ``config["env"]``).
        refinement: with ``refine``, the :class:`~torchrl_trees.refine.RefineResult` of refining the
            selected tree (``None`` without, or when the tree had too few free parameters to refine).
        unrefined_test_returns: with ``refine``, the selected tree's returns before refinement on
            the same test episodes, ``[test_episodes]``.
        unrefined_selection_return: with ``refine``, the selection return before refinement.
        fidelity: the tree's agreement with the oracle on the states of its test episodes
            (:func:`~torchrl_trees.collectors.fidelity`: ``accuracy``, or ``r2`` and
            ``mean_abs_action_error``, and ``states``); ``unrefined_fidelity``: with ``refine``, the
            selected tree's on its own test episodes.
        env_steps: environment steps per phase: ``sampling`` (the oracle's own episodes: EPS, ITER's
            initial data, BB's box), ``evaluation`` (selection), ``reselection`` (``final_episodes``),
            ``test`` (trees and oracle), ``refinement`` and ``total``.
        steps_per_second: ``env_steps`` per second of each phase (``None`` for a phase without steps).
        oracle_training_frames: the env frames the oracle was trained on, where its checkpoint records
            them (the shipped zoo oracles and ``examples/train_oracle.py``'s do; SB3 imports do not),
            so that a run's cost can be told with its oracle's: ``None`` where unknown.
        test_distances / oracle_distances: for a locomotion task (``EnvSpec.forward_velocity``:
            Hopper, HalfCheetah, Walker2d, Swimmer), how far the tree's and the oracle's bodies
            travelled in each test episode (:meth:`~torchrl_trees.rollout.EvaluationResult.distance`),
            ``None`` otherwise: a return without distance is an alive-bonus exploit, not a gait.
    """

    tree: ObliqueTree
    selection_return: float
    test_returns: torch.Tensor
    oracle_returns: torch.Tensor | None
    history: list[IterationRecord]
    dataset: TensorDict | None
    oracle_queries: int | None
    times: dict[str, float]
    config: dict[str, Any] = field(default_factory=dict)
    env_spec: EnvSpec | None = None
    refinement: RefineResult | None = None
    unrefined_test_returns: torch.Tensor | None = None
    unrefined_selection_return: float | None = None
    fidelity: dict[str, Any] | None = None
    unrefined_fidelity: dict[str, Any] | None = None
    test_distances: torch.Tensor | None = None
    oracle_distances: torch.Tensor | None = None
    env_steps: dict[str, int] = field(default_factory=dict)
    steps_per_second: dict[str, float | None] = field(default_factory=dict)
    oracle_training_frames: int | None = None

    @property
    def test_return(self) -> float:
        return float(self.test_returns.mean())

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary of the run (what ``summary.json`` holds).

        Undefined values are ``None`` (``null`` in JSON), never NaN: ``test_return_std`` of a single
        test episode, ``oracle_return`` when the oracle was not measured, ``reward_threshold`` and
        ``solved`` for an env without a threshold, ``oracle_training_frames`` where the oracle's
        checkpoint does not record them; every oracle field (and ``dataset_size``) of a search
        without an oracle (:func:`torchrl_trees.direct.search`). A refined run (``refine``) adds ``refine``
        (:meth:`~torchrl_trees.refine.RefineResult.summary` or ``None``), ``unrefined_test_return``
        ``unrefined_selection_return`` and ``unrefined_fidelity`` (see the attributes).
        ``versus_oracle`` is the paired comparison with the oracle on the test episodes
        (:func:`versus_oracle`).
        """
        spec = self.env_spec or get_spec(self.config["env"])
        threshold = spec.reward_threshold
        oracle = self.oracle_returns
        refined = {}
        if self.config.get("refine") is not None:
            unrefined = self.unrefined_test_returns
            refined = {
                "refine": None if self.refinement is None else self.refinement.summary(),
                "unrefined_test_return": None if unrefined is None else float(unrefined.double().mean()),
                "unrefined_selection_return": self.unrefined_selection_return,
                "unrefined_fidelity": self.unrefined_fidelity,
            }
        return json_ready({
            "env": spec.name,
            "sampler": self.config["sampler"],
            "tree": self.config["tree"],
            "depth": self.config["depth"],
            "seed": self.config["seed"],
            "reward_threshold": threshold,
            "oracle_return": None if oracle is None else float(oracle.mean()),
            "oracle_return_std": None if oracle is None else _std(oracle),
            "versus_oracle": versus_oracle(self.test_returns, oracle),
            "selection_return": self.selection_return,
            "test_return_mean": self.test_return,
            "test_return_std": _std(self.test_returns),
            "test_episodes": int(self.test_returns.numel()),
            "solved": None if threshold is None else self.test_return >= threshold,
            "fidelity": self.fidelity,
            "test_distance_mean": _mean(self.test_distances),
            "oracle_distance_mean": _mean(self.oracle_distances),
            "dataset_size": None if self.dataset is None else int(self.dataset.numel()),
            "oracle_queries": None if self.oracle_queries is None else int(self.oracle_queries),
            "oracle_training_frames": self.oracle_training_frames,
            "n_parameters": int(self.tree.n_parameters()),
            "wall_time": dict(self.times),
            "env_steps": dict(self.env_steps),
            "steps_per_second": dict(self.steps_per_second),
            **refined,
            "history": [asdict(h) for h in self.history],
            "config": self.config,
        })

    def save_tree(self, directory: str | os.PathLike) -> dict[str, Path]:
        """Write ``tree.pt`` and ``tree.txt`` (the rules) into ``directory``, each atomically."""
        return RunDir(directory).write_tree(self.tree)

    def save_summary(self, directory: str | os.PathLike, **extra: Any) -> Path:
        """Write ``summary.json`` (the summary and ``extra`` entries) into ``directory``, atomically.

        Strict JSON: a NaN or infinity anywhere raises ``ValueError`` instead of writing ``NaN``.
        """
        return RunDir(directory).write_summary({**self.summary(), **json_ready(extra)})

    def save(self, directory: str | os.PathLike) -> dict[str, Path]:
        """Write ``tree.pt``, ``tree.txt`` and, last (a directory that has it holds a complete set),
        ``summary.json`` into ``directory``, each atomically."""
        paths = self.save_tree(directory)
        paths["summary"] = self.save_summary(directory)
        return paths


def _std(values: torch.Tensor) -> float | None:
    """The sample standard deviation, ``None`` where it is undefined (fewer than two values)."""
    return float(values.std()) if values.numel() > 1 else None


def versus_oracle(tree_returns: torch.Tensor, oracle_returns: torch.Tensor | None) -> dict[str, Any] | None:
    """The tree against its oracle on the same test episodes: a paired comparison.

    ``difference``: the mean over episodes of tree minus oracle; ``standard_error``: its standard
    error; ``p_value``: one-sided, of a paired t-test that the tree's mean return is above the
    oracle's (``None`` where every episode's difference is the same, e.g. 500 against 500 on
    CartPole: then there is nothing to test); ``better``: ``p_value < 0.05``. ``None`` without an
    oracle or with fewer than two episodes.

    >>> versus_oracle(torch.tensor([3.0, 4.0, 5.0]), torch.tensor([1.0, 1.0, 2.0]))["difference"]
    2.6666666666666665
    """
    if oracle_returns is None or oracle_returns.numel() != tree_returns.numel() or tree_returns.numel() < 2:
        return None
    d = (tree_returns.double() - oracle_returns.double()).reshape(-1)
    n, mean, sd = d.numel(), float(d.mean()), float(d.std())
    se = sd / math.sqrt(n)
    p_value = None
    if se > 0:
        # scipy comes with scikit-learn; imported only when needed
        from scipy.stats import t as student_t

        p_value = float(student_t.sf(mean / se, n - 1))
    return {"difference": mean, "standard_error": se, "p_value": p_value,
            "better": p_value is not None and p_value < 0.05, "episodes": n}


def json_ready(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, ±inf) replaced by ``None``, recursively.

    >>> json_ready({"std": float("nan"), "returns": [1.0, float("inf")]})
    {'std': None, 'returns': [1.0, None]}
    """
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


MAX_DEPTH = 12
"""Deepest tree :func:`distill` accepts. A depth-``d`` tree is stored complete: ``2**d - 1`` nodes of
``D`` weights and ``2**d`` leaves for each of the ``n_trees`` candidates, and fitting and evaluating
it touch every node, so time and memory double with every level. Ten LunarLander candidates (D = 8)
on 2,000 samples took 8 s and 0.6 GB at depth 12, 124 s and 1.6 GB at depth 16; depth 24 runs out
of minutes and gigabytes in the first iteration. The paper's trees are 1 to 10 deep."""


@dataclass(frozen=True, eq=False)
class DistillArguments(SearchingArguments):
    """:func:`distill`'s arguments but the oracle (see there), checked once before any work.

        >>> args = DistillArguments("cartpole", sampler="eps", depth=3)
        >>> args.env.spec.name, args.sampler, args.refine
        ('cartpole', EpsOptions(n_samples=30000), None)
    """

    sampler: str | SamplerOptions | dict[str, Any] = "iter"
    tree: str = "opct"
    depth: int = 5
    n_trees: int = 10
    eval_episodes: int = 100
    test_episodes: int = 100
    final_episodes: int = 100
    evaluate_oracle: bool = True
    tree_kwargs: dict[str, Any] | None = None
    refine: RefineOptions | dict[str, Any] | None = None

    def __post_init__(self):
        super().__post_init__()
        spec = self.env.spec
        object.__setattr__(self, "sampler", sampler_options(self.sampler))
        if self.tree not in TREE_KINDS:
            raise ValueError(f"unknown tree kind {self.tree!r}; valid kinds are: {', '.join(TREE_KINDS)}")
        if self.tree == "linear" and spec.discrete:
            raise ValueError(f"tree='linear' (linear leaves) computes continuous actions, but {spec.name}'s "
                             f"actions are discrete ({spec.n_actions} choices); use tree='opct' or 'cart'")
        check_int("depth", self.depth, minimum=1, maximum=MAX_DEPTH,
                  why=f": a depth-d tree stores 2**d - 1 nodes of {spec.observation_dim} weights for each "
                      f"of the {self.n_trees} candidates, and time and memory double with every level "
                      f"(depth {MAX_DEPTH} is already 2**{MAX_DEPTH} = {2**MAX_DEPTH} leaves per tree; the "
                      "paper's trees are 1 to 10 deep)")
        check_positive(n_trees=self.n_trees, eval_episodes=self.eval_episodes, test_episodes=self.test_episodes)
        check_int("final_episodes", self.final_episodes, minimum=0)
        check_bool("evaluate_oracle", self.evaluate_oracle)
        if self.tree_kwargs is not None and not isinstance(self.tree_kwargs, dict):
            raise ValueError(f"tree_kwargs must be a dict of fitter hyperparameters, got {self.tree_kwargs!r}")
        object.__setattr__(self, "tree_kwargs", dict(self.tree_kwargs or {}))
        if "warm_start" in self.tree_kwargs:
            check_bool("tree_kwargs['warm_start']", self.tree_kwargs["warm_start"])
            if self.tree_kwargs["warm_start"] and (self.tree == "cart" or self.sampler.name != "iter"):
                raise ValueError("warm_start=True starts each ITER refit from the last iteration's OPCT splits: "
                                 f"it needs sampler 'iter' and tree 'opct' or 'linear', got {self.sampler.name!r} "
                                 f"and {self.tree!r}")
        object.__setattr__(self, "refine", refine_options(self.refine))
        if self.refine is not None and self.refine.max_env_steps is not None:
            fixed = (self.refine.episodes + self.refine.final_episodes) * spec.max_episode_steps
            if self.refine.max_env_steps < fixed:  # the units and a final of the start tree alone
                raise ValueError(f"refine.max_env_steps={self.refine.max_env_steps:,} is below what refinement "
                                 f"spends without a single generation, up to {fixed:,} env steps on {spec.name} "
                                 f"({self.refine.episodes} + {self.refine.final_episodes} episodes of up to "
                                 f"{spec.max_episode_steps} steps); raise it or lower episodes / final_episodes")
        self.sampler.check(spec, eval_episodes=self.eval_episodes)

    def config(self) -> dict[str, Any]:
        """The run's record (:attr:`DistillResult.config`)."""
        spec, options = self.env.spec, self.sampler
        config = self.tagged({
            "env": spec.name, "sampler": options.name, "tree": self.tree, "depth": self.depth,
            "n_trees": self.n_trees, "sampler_options": asdict(options), "eval_episodes": self.eval_episodes,
            "test_episodes": self.test_episodes, "final_episodes": self.final_episodes,
            "evaluate_oracle": self.evaluate_oracle, "seed": self.seed, "tree_kwargs": self.tree_kwargs,
            "refine": None if self.refine is None else asdict(self.refine),
        })
        if self.env.kind != "registry":
            config["env_spec"] = {"gym_id": spec.gym_id, "max_episode_steps": spec.max_episode_steps,
                                  "reward_threshold": spec.reward_threshold}
        return config


def distill(
    oracle: TensorDictModuleBase,
    env,
    *,
    sampler: str | SamplerOptions = "iter",
    tree: str = "opct",
    depth: int = 5,
    n_trees: int = 10,
    eval_episodes: int = 100,
    test_episodes: int = 100,
    final_episodes: int = 100,
    evaluate_oracle: bool = True,
    seed: int = 0,
    tree_kwargs: dict[str, Any] | None = None,
    refine: RefineOptions | dict[str, Any] | None = None,
    logger_=None,
    progress: bool = True,
    num_threads: int | None = 1,
    backend: str = "auto",
    search_backend: str = "auto",
) -> DistillResult:
    """Distil ``oracle`` into an oblique (OPCT) or axis-parallel (CART) tree of depth ``depth``.

    Args:
        oracle: deterministic TorchRL actor for ``env`` (``"observation"`` -> ``"action"``; discrete
            actions as indices or one-hot vectors, whatever the env's encoding).
        env: a registry name (a key of :data:`torchrl_trees.envs.ENVS`: the fast batched torch
            envs), a gymnasium id (``"Acrobot-v1"`` is the registry's acrobot,
            ``"LunarLanderContinuous-v3"`` gets a spec built from the env) or ``Env``, a TorchRL
            ``EnvBase`` (``TransformedEnv`` stacks included) or a zero-argument constructor of one;
            for an explicit step limit or solved threshold pass
            ``resolve_env(env, max_episode_steps=..., reward_threshold=...)``
            (:func:`~torchrl_trees.envs.resolve_env`, which says what is supported).
        sampler: the sampler and its options: :class:`~torchrl_trees.collectors.IterOptions`
            (Algorithm 1: ``n_base``, ``n_samp``, ``iterations``, ``only_disagreements``),
            :class:`~torchrl_trees.collectors.EpsOptions` (oracle episodes: ``n_samples``) or
            :class:`~torchrl_trees.collectors.BBOptions` (bounding box: ``n_samples``,
            ``iqr_factor``); a name, ``"iter"``, ``"eps"`` or ``"bb"``, means its paper defaults.
        tree: ``"opct"``, ``"cart"`` or ``"linear"`` (OPCT splits with sparse linear leaves, for
            continuous actions: :func:`~torchrl_trees.fitting.fit_linear`).
        depth: tree depth ``d``, 1 to :data:`MAX_DEPTH`.
        n_trees: candidate trees per iteration (``T_max``), fitted and evaluated as one batch.
        eval_episodes: episodes per candidate for selection (``n_eps``).
        test_episodes: fresh episodes for the final, unbiased test of the returned tree.
        final_episodes: re-select the returned tree among the best candidates of each iteration on
            this many fresh episodes (``0``: Algorithm 1's pick, the running maximum over all
            candidates, which favours the luckiest). Not part of the paper; on pendulum at depth 5
            it lifted the mean test return over 5 seeds from -188 to -169.
        evaluate_oracle: also measure the oracle on the test episodes (for the summary).
        tree_kwargs: extra hyperparameters for the fitter (e.g. OPCT's ``C``, ``max_iter``,
            ``direction_tol``); ``warm_start=True`` (ITER with OPCT splits) starts each refit's
            nodes from the last iteration's candidates' splits (``fit_opct(warm_start=...)``).
        refine: refine the selected tree for return before the test
            (:func:`torchrl_trees.refine.refine` with these :class:`~torchrl_trees.refine.RefineOptions`,
            or a mapping of them, on its own episode seeds ``derive_seed(seed, "refine", ...)``);
            the test then measures the refined tree, and the selected tree before refinement on the
            same test episodes (``unrefined_test_returns``). ``None``: no refinement (the paper).
        seed, logger_, progress, num_threads: as in :func:`~torchrl_trees.refine.refine`
            (scalars per iteration, a progress bar over iterations).
        backend: the env backend of the test (the tree's, the unrefined tree's and the oracle's):
            ``"auto"`` or any backend of :func:`~torchrl_trees.rollout.evaluate`, e.g.
            ``"envpool"`` for EnvPool's much faster simulation of every gymnasium id it has
            (LunarLander, LunarLanderContinuous, BipedalWalker, the MuJoCo v5 tasks).
            ``"fused"`` (what ``"auto"`` picks for the trees on the six torch envs) evaluates the
            trees in C and the oracle on the torch env, on the same episodes.
        search_backend: the env backend of the search's episodes (the candidates' selection, the
            re-selection, refinement; :func:`~torchrl_trees.rollout.search_backend`): ``"auto"``,
            EnvPool where ``backend`` is ``"auto"``, the env would step in gymnasium and EnvPool is
            installed and has it (LunarLander: the search several times faster, gymnasium still the
            test), else ``backend``; ``"test"``: ``backend``; or any backend by name. The config
            records it (``search_backend``) where it is not the test's.

    Every argument is checked before any work starts (:class:`DistillArguments`: ``ValueError``
    naming it); ``env`` is resolved once, here, and every step after runs on the resolved env.

    Returns:
        A :class:`DistillResult`.

    Example:
        >>> from torchrl_trees.collectors import IterOptions
        >>> from torchrl_trees.oracles import load_oracle
        >>> result = distill(load_oracle("cartpole"), "cartpole", depth=1, n_trees=2,
        ...                  sampler=IterOptions(n_base=1000, n_samp=200, iterations=1),
        ...                  eval_episodes=2, test_episodes=2, final_episodes=0, progress=False)
        >>> result.tree.depth, len(result.history), result.dataset.numel()
        (1, 2, 1200)
    """
    if oracle is None:
        raise ValueError("distill needs an oracle to imitate; without one, search the tree for return "
                         "directly: torchrl_trees.direct.search(env, depth=...) (oracle=none in Hydra)")
    values = locals()  # the parameters but the oracle are the fields of DistillArguments
    args = DistillArguments(**{f.name: values[f.name] for f in fields(DistillArguments)})
    with torch_threads(num_threads):
        return _distill(oracle, args)


def _distill(oracle: TensorDictModuleBase, args: DistillArguments) -> DistillResult:
    """:func:`distill` on checked arguments."""
    resolved, options, seed, backend, sink = args.env, args.sampler, args.seed, args.backend, args.sink
    spec, action_spec, fit = resolved.spec, resolved.action_spec, TREE_KINDS[args.tree]

    def run(trees: ObliqueTree, episodes: int, seed_: int, record: bool = False, progress: bool = False,
            test: bool = False):  # the search's episodes on args.search, the test's on backend
        return evaluate(TreePolicy(trees, action_spec), resolved, episodes=episodes, seed=seed_,
                        record_observations=record, progress=progress, backend=backend if test else args.search,
                        num_threads=None)  # distill's num_threads holds

    times = {"fitting": 0.0, "evaluation": 0.0, "labelling": 0.0}
    steps = dict.fromkeys(("sampling", "evaluation", "reselection", "test", "refinement"), 0)
    seconds = dict.fromkeys(steps, 0.0)  # of each phase, for its steps per second
    start = time.perf_counter()
    # ---- initial data (line 1 of Algorithm 1; all of EPS and BB)
    buffer = make_dataset_buffer(options.capacity)
    t0 = time.perf_counter()
    initial = options.initial_data(oracle, resolved, seed=derive_seed(seed, "initial"), replay_buffer=buffer)
    for _ in initial:
        pass
    seconds["sampling"] = time.perf_counter() - t0
    times["labelling"] += seconds["sampling"]
    steps["sampling"] = initial.env_steps
    more = options.iteration_data(oracle, resolved, seed=derive_seed(seed, "choice"), replay_buffer=buffer)

    # ---- iterations 0 .. I_max
    best: tuple[float, ObliqueTree, torch.Tensor | None] | None = None
    finalists: list[ObliqueTree] = []  # the best candidate of every iteration
    previous: ObliqueTree | None = None  # the last iteration's candidates (tree_kwargs warm_start)
    history: list[IterationRecord] = []
    bar = progress_bar(args.progress, range(options.iterations + 1), unit="it", leave=True, dynamic_ncols=True,
                       desc=f"{options.name.upper()} {args.tree.upper()} d={args.depth} {spec.name}")
    for i in bar:
        data = buffer[:]
        t0 = time.perf_counter()
        fit_kwargs = dict(args.tree_kwargs)
        if fit_kwargs.pop("warm_start", False):  # each refit starts from the last iteration's trees
            fit_kwargs["warm_start"] = previous
        candidates = _fit(fit, data, spec, depth=args.depth, n_trees=args.n_trees,
                          seed=derive_seed(seed, "fit", i), **fit_kwargs)
        previous = candidates
        fit_time = time.perf_counter() - t0
        t0 = time.perf_counter()
        evaluation = run(candidates, args.eval_episodes, derive_seed(seed, "select", i),
                         record=more is not None)
        eval_time = time.perf_counter() - t0
        steps["evaluation"] += int(evaluation.lengths.sum())
        returns = evaluation.returns.double().mean(-1)  # [T]
        j = int(returns.argmax())
        finalists.append(candidates[j])
        if best is None or returns[j] > best[0]:
            visited = evaluation.member_observations(j) if more is not None else None
            best = (float(returns[j]), candidates[j], visited)
        label_time = 0.0
        if more is not None and i < options.iterations:
            t0 = time.perf_counter()
            more.update_policy(TreePolicy(best[1], action_spec), best[2], iteration=i + 1)
            next(iter(more))
            label_time = time.perf_counter() - t0
        times["fitting"] += fit_time
        times["evaluation"] += eval_time
        seconds["evaluation"] += eval_time
        times["labelling"] += label_time
        record = IterationRecord(
            iteration=i, candidate_returns=[float(r) for r in returns],
            best_return=float(returns[j]), best_so_far_return=best[0],
            dataset_size=data.numel(), samples_added=len(buffer) - data.numel(), fit_time=fit_time,
            eval_time=eval_time, label_time=label_time,
        )
        history.append(record)
        sink.scalars({
            "return/best_of_iteration": record.best_return,
            "return/best_so_far": record.best_so_far_return,
            "return/candidates_mean": float(returns.mean()),
            "dataset/size": record.dataset_size,
            "time/fit": fit_time, "time/eval": eval_time, "time/label": label_time,
        }, step=i)
        bar.set_postfix(best=f"{record.best_so_far_return:.1f}", data=str(record.dataset_size))
        logger.info("iteration %d: best %.2f, best so far %.2f, dataset %d",
                    i, record.best_return, record.best_so_far_return, record.dataset_size)
    oracle_queries = initial.oracle_queries + (0 if more is None else more.oracle_queries)

    # ---- unbiased test of the returned tree (and of the oracle on the same episodes)
    selection_return, best_tree, _ = best
    if args.final_episodes and len(finalists) > 1:
        # Re-select among the iterations' winners on fresh episodes: the winner of the running
        # max over all candidates is the luckiest as much as the best (the winner's curse).
        t0 = time.perf_counter()
        final = run(ObliqueTree.stack(finalists), args.final_episodes, derive_seed(seed, "final"))
        k = int(final.returns.double().mean(-1).argmax())
        best_tree, selection_return = finalists[k], float(final.returns[k].double().mean())
        seconds["reselection"] = time.perf_counter() - t0
        times["evaluation"] += seconds["reselection"]
        steps["reselection"] = int(final.lengths.sum())
    # ---- return-driven refinement of the selected tree, on its own episode seeds
    unrefined_tree, unrefined_selection, refinement = best_tree, selection_return, None
    if args.refine is not None:
        refinement = _refine_selected(best_tree, args, times=times, oracle=oracle)
        if refinement is not None:
            best_tree, selection_return = refinement.tree, refinement.refined_return
            steps["refinement"], seconds["refinement"] = refinement.env_steps, times["refinement"]
    t0 = time.perf_counter()
    test_seed, test_episodes = derive_seed(seed, "test"), args.test_episodes
    # the visited states are recorded for the fidelity (the returns are the same either way)
    test = run(best_tree, test_episodes, test_seed, record=True, progress=args.progress, test=True)
    unrefined_test = None
    if args.refine is not None:  # the selected tree before refinement, on the same test episodes
        unrefined_test = test if refinement is None else run(unrefined_tree, test_episodes, test_seed, record=True,
                                                             test=True)
    oracle_test = None
    if args.evaluate_oracle:
        oracle_test = evaluate(  # on the trees' test episodes, whichever runner runs it (a walker's
            oracle, resolved, episodes=test_episodes, seed=test_seed,  # states give its distance)
            record_observations=spec.forward_velocity is not None,
            progress=args.progress, backend=episodes_backend(backend, oracle, resolved), num_threads=None,
        )
    seconds["test"] = time.perf_counter() - t0
    times["evaluation"] += seconds["test"]
    tested = {id(r): r for r in (test, unrefined_test, oracle_test) if r is not None}.values()
    steps["test"] = sum(int(r.lengths.sum()) for r in tested)
    agreement = fidelity(TreePolicy(best_tree, action_spec), oracle, test.observations, spec)
    unrefined_agreement = agreement if unrefined_test is None or unrefined_test is test else fidelity(
        TreePolicy(unrefined_tree, action_spec), oracle, unrefined_test.observations, spec)
    times["total"] = time.perf_counter() - start
    steps["total"], seconds["total"] = sum(steps.values()), times["total"]
    result = DistillResult(
        tree=best_tree, selection_return=selection_return,
        test_returns=test.returns.reshape(-1),
        oracle_returns=None if oracle_test is None else oracle_test.returns.reshape(-1), history=history,
        dataset=buffer[:], oracle_queries=oracle_queries, times=times, config=args.config(),
        env_spec=spec, refinement=refinement,
        unrefined_test_returns=None if unrefined_test is None else unrefined_test.returns.reshape(-1),
        unrefined_selection_return=None if args.refine is None else unrefined_selection,
        fidelity=agreement, unrefined_fidelity=None if args.refine is None else unrefined_agreement,
        env_steps=steps,
        steps_per_second={k: n / seconds[k] if n and seconds[k] > 0 else None for k, n in steps.items()},
        oracle_training_frames=oracle_training_frames(oracle),
        test_distances=_distances(test, spec), oracle_distances=_distances(oracle_test, spec),
    )
    scalars = {"test/return_mean": result.test_return, "test/return_std": _std(result.test_returns),
               **{f"fidelity/{k}": v for k, v in result.fidelity.items() if k != "states"},
               **{f"env_steps/{k}": v for k, v in steps.items()},
               **{f"steps_per_second/{k}": v for k, v in result.steps_per_second.items()}}
    sink.scalars({k: v for k, v in scalars.items() if v is not None}, step=options.iterations)
    logger.info("test return %.2f over %d episodes; %s; %d env steps in %.1f s (%.0f steps/s)",
                result.test_return, test_episodes, fidelity_text(result.fidelity), steps["total"],
                times["total"], steps["total"] / times["total"])
    sink.text("tree/rules", best_tree.to_text())
    return result


def _distances(result, spec) -> torch.Tensor | None:
    """Per test episode, how far a locomotion task's body travelled (``None`` for other tasks)."""
    distance = None if result is None else result.distance(spec)
    return None if distance is None else distance.reshape(-1)


def _mean(values: torch.Tensor | None) -> float | None:
    return None if values is None else float(values.double().mean())


def oracle_training_frames(oracle) -> int | None:
    """The env frames ``oracle`` was trained on, from its checkpoint's metadata
    (``oracle.oracle_info["metadata"]["frames"]``, :func:`~torchrl_trees.oracles.load_checkpoint`'s);
    ``None`` where it records none (an SB3 import, a hand-made actor).

    >>> from torchrl_trees.oracles import load_oracle
    >>> oracle_training_frames(load_oracle("cartpole")) > 0, oracle_training_frames(object())
    (True, None)
    """
    info = getattr(oracle, "oracle_info", None)
    metadata = info.get("metadata") if isinstance(info, dict) else None
    frames = metadata.get("frames") if isinstance(metadata, dict) else None
    return frames if isinstance(frames, int) and not isinstance(frames, bool) and frames >= 0 else None


def _refine_selected(tree: ObliqueTree, args: DistillArguments, *, times: dict[str, float],
                     oracle: TensorDictModuleBase | None = None) -> RefineResult | None:
    """Refine the selected tree (``None``, with a warning, when it has too few free parameters).

    ``keep_sparsity=None`` means "as the fitter grew it": a CART tree stays axis-parallel, an OPCT
    tree may tilt every split, even one that came out axis-parallel (refine's own guess from the
    weights would freeze such a split's direction: a depth-1 OPCT tree ``velocity <= t`` could only
    move its threshold).
    """
    times["refinement"] = 0.0
    options = args.refine
    if options.keep_sparsity is None:
        options = replace(options, keep_sparsity=args.tree == "cart")
    n_free = free_parameters(tree, options.keep_sparsity)
    if n_free < 2:
        logger.warning("the selected tree has %d free parameter(s), too few to refine (CMA-ES needs 2); "
                       "it is tested as selected", n_free)
        return None
    t0 = time.perf_counter()
    on = RunArguments(args.env, seed=args.seed, logger_=args.logger_, progress=args.progress,  # the search's
                      num_threads=args.num_threads, backend=args.search)  # backend, the sink's logger
    result = _refine(tree, on, options, oracle=oracle)
    times["refinement"] = time.perf_counter() - t0
    return result


def _fit(fit, data: TensorDict, spec, *, depth: int, n_trees: int, seed: int, **kwargs) -> ObliqueTree:
    obs = data["observation"]
    kwargs.update(feature_names=spec.observation_names, action_names=spec.action_names)
    if spec.discrete:
        return fit(obs, data["action"].reshape(-1), depth=depth, n_trees=n_trees, task="classification",
                   n_classes=spec.n_actions, seed=seed, **kwargs)
    if fit is fit_linear:  # linear leaves extrapolate: the tree clips its output to the env's bounds
        kwargs.update(action_low=spec.action_low, action_high=spec.action_high)
    return fit(obs, data["action"].reshape(obs.shape[0], -1), depth=depth, n_trees=n_trees,
               task="regression", seed=seed, **kwargs)
