"""DIRECT: a tree of a given depth searched for return directly, without an oracle.

:func:`~torchrl_trees.distillation.distill` imitates an oracle; :func:`~torchrl_trees.refine.refine`
then tunes the tree for return. Started from a random tree instead of a distilled one, refinement
often needs no oracle at all: :func:`search` is that search, reported as its own method,
``DIRECT+OPCT`` (``DIRECT+CART`` for axis-parallel trees). It runs

1. **states**: a uniformly random policy plays ``init_episodes`` episodes (their states place the
   first start's hyperplanes and set the units of every start);
2. **starts**: ``starts`` independent CMA-ES runs (:func:`~torchrl_trees.refine.refine`, each on its
   own episode seeds and its share of the budget), each from its own random tree (``init``):

   - ``"median"``: random hyperplanes, each through the median of the states that reach its node
     (a random direction in standardised units; axis-parallel: a random feature), so that every
     split halves its states; random leaves (a random action each, or uniform in the action
     bounds). From the second start on, the states are the random policy's and those the best
     tree so far visits on ``episodes`` episodes, so new hyperplanes cut where a good policy goes;
   - ``"random"``: random hyperplanes at a random offset (``N(0, 1)`` standard deviations) from the
     random policy's mean state, and zero leaves (class scores 0: every action ties and CMA-ES's
     first samples choose each leaf's action at random; regression: the centre of the bounds);
3. **re-selection**: with ``starts > 1`` the starts' trees meet on ``final_episodes`` fresh episodes
   and the best is kept (its mean there is the selection return);
4. **test**: on the same ``test_episodes`` held-out episodes as a distilled run of the same seed
   (``derive_seed(seed, "test")``).

The budget is in env steps (``max_env_steps``: a hard cap on 1-3, the test's steps are counted
apart) and optionally seconds (``max_seconds``, a safety cap on the starts; it makes a run depend
on the machine). The result, a :class:`SearchResult`, is a
:class:`~torchrl_trees.distillation.DistillResult` whose summary
has every field of a distilled run's, the oracle's as ``None`` (no oracle return, fidelity or
dataset), ``sampler: "direct"`` and each start's refinement under ``starts``.
"""

from __future__ import annotations

import inspect
import logging
import time
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors.options import check_int
from torchrl_trees.distillation import MAX_DEPTH, DistillResult, _distances, _std, json_ready
from torchrl_trees.envs import EnvSpec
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

__all__ = ["INITS", "KINDS", "SearchArguments", "SearchResult", "random_policy", "search", "start_tree"]

logger = logging.getLogger(__name__)

INITS = ("median", "random")
"""The start trees :func:`search` can draw (see the module): ``"median"``, ``"random"``."""

KINDS = ("opct", "cart", "linear")
"""The trees :func:`search` searches: oblique (``"opct"``) or axis-parallel (``"cart"``) splits with
constant leaves, or oblique splits with dense linear leaves ``a = clip(W x + b)`` (``"linear"``,
continuous actions only: every leaf weight is searched, a linear policy per leaf)."""

LINEAR_START = 1e-3
"""The start trees' linear-leaf weights, in standardised units (observation std per action half-range):
random and this small, so that the start acts as its constant leaves do while every weight is one
the search may move (the codec searches the non-zero weights of a leaf)."""

ZERO_MARGIN = 1e-3
"""The classification leaves' starting margin of ``init="random"`` (zero leaves): next to ``sigma``
nothing, so CMA-ES's samples choose each leaf's action at random, yet positive as refine needs."""


def _bounds(spec: EnvSpec) -> tuple[torch.Tensor, torch.Tensor]:
    return (torch.tensor(spec.action_low, dtype=torch.float64),
            torch.tensor(spec.action_high, dtype=torch.float64))


class _RandomActions(nn.Module):
    """Observations ``[*B, D]`` -> uniformly random actions ``[*B]`` / ``[*B, n]`` / ``[*B, A]`` in the
    encoding of ``action_spec`` (index, one-hot, continuous within the bounds; ``N(0, 1)`` where a
    bound is infinite), drawn from a generator seeded with ``seed``."""

    def __init__(self, spec: EnvSpec, action_spec, seed: int):
        super().__init__()
        from torchrl.data import Composite, OneHot

        if isinstance(action_spec, Composite):
            action_spec = action_spec["action"]
        self.spec, self.dtype = spec, action_spec.dtype
        self.onehot = isinstance(action_spec, OneHot)
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        batch, g = observation.shape[:-1], self.generator
        if self.spec.discrete:
            action = torch.randint(self.spec.n_actions, batch, generator=g)
            return (nn.functional.one_hot(action, self.spec.n_actions) if self.onehot else action).to(self.dtype)
        low, high = _bounds(self.spec)
        finite = torch.isfinite(low) & torch.isfinite(high)
        u = torch.rand(*batch, low.numel(), generator=g, dtype=torch.float64)
        normal = torch.randn(*batch, low.numel(), generator=g, dtype=torch.float64)
        span = torch.where(finite, high - low, 0.0)
        return torch.where(finite, torch.where(finite, low, 0.0) + span * u, normal).to(self.dtype)


def random_policy(env, seed: int) -> TensorDictModule:
    """A uniformly random policy for ``env`` (a :class:`~torchrl_trees.envs.ResolvedEnv`):
    ``"observation"`` -> ``"action"``; the same ``seed`` and calls give the same actions.

    >>> from torchrl_trees.envs import resolve_env
    >>> result = evaluate(random_policy(resolve_env("cartpole"), seed=0), "cartpole", episodes=4, seed=0,
    ...                   progress=False)
    >>> bool((result.lengths < 100).all())     # a random policy drops the pole within ~20 steps
    True
    """
    return TensorDictModule(_RandomActions(env.spec, env.action_spec, seed), in_keys=["observation"],
                            out_keys=["action"])


def start_tree(spec: EnvSpec, depth: int, states: torch.Tensor, *, tree: str = "opct", init: str = "median",
               generator: torch.Generator | None = None, scale_states: torch.Tensor | None = None) -> ObliqueTree:
    """A random tree of ``depth`` for ``spec``'s env, to start a search from (see the module).

    Args:
        spec: the env's spec (observation size, actions, bounds, names).
        depth: tree depth ``d >= 1``; every node is a real split.
        states: ``[N, D]`` observations that place the hyperplanes (``init="median"``: each node's
            split passes through the median of the states that reach it).
        tree: ``"opct"`` (oblique: random directions) or ``"cart"`` (axis-parallel: random features).
        init: ``"median"`` or ``"random"`` (random offsets from the mean state, zero leaves).
        generator: the random stream (``None``: a fresh unseeded one).
        scale_states: the states whose mean and standard deviation give the units of a random
            direction (default ``states``).

    Example:
        >>> from torchrl_trees.envs import ENVS
        >>> states = torch.randn(500, 2, generator=torch.Generator().manual_seed(0))
        >>> t = start_tree(ENVS["mountaincar"], 2, states, generator=torch.Generator().manual_seed(1))
        >>> t.depth, t.kind, t.n_outputs, bool((t.weight != 0).any(-1).all())
        (2, 'classification', 3, True)
        >>> right = (states @ t.weight[0] > t.threshold[0]).double().mean()   # the root halves its states
        >>> abs(float(right) - 0.5) < 0.01
        True
    """
    if init not in INITS:
        raise ValueError(f"unknown init {init!r}; valid inits are: {', '.join(INITS)}")
    if tree not in KINDS:
        raise ValueError(f"unknown tree kind {tree!r}; valid kinds are: {', '.join(KINDS)}")
    if tree == "linear" and spec.discrete:
        raise ValueError(f"tree='linear' (linear leaves) computes continuous actions, but {spec.name}'s actions are "
                         f"discrete; use tree='opct' or 'cart'")
    g = generator if generator is not None else torch.Generator()
    x = states.detach().to(torch.float64).reshape(-1, spec.observation_dim)
    ref = x if scale_states is None else scale_states.detach().to(torch.float64).reshape(-1, spec.observation_dim)
    mu, std = ref.mean(0), ref.std(0) if ref.shape[0] > 1 else torch.ones(ref.shape[1], dtype=torch.float64)
    s = torch.where(std > 1e-8 * (1 + mu.abs()), std, torch.ones_like(std))
    n, d = 2**depth - 1, spec.observation_dim
    weight, threshold = torch.zeros(n, d, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    node = torch.zeros(x.shape[0], dtype=torch.long)  # the node each state reaches at the current level
    for i in range(n):
        if tree != "cart":
            u = torch.randn(d, generator=g, dtype=torch.float64)
            u = u / u.norm()
        else:
            u = torch.zeros(d, dtype=torch.float64)
            u[int(torch.randint(d, (1,), generator=g))] = 1.0
        w = u / s  # u·z in standardised units z = (x - mu) / s
        if init == "median":
            here = x[node == i]
            threshold[i] = float(((here if here.shape[0] >= 2 else x) @ w).median())
        else:
            threshold[i] = w @ mu + float(torch.randn(1, generator=g, dtype=torch.float64))
        weight[i] = w
        if 2 * i + 1 < n:  # route this node's states to its children
            at = node == i
            node[at] = 2 * i + 1 + (x[at] @ w > threshold[i]).long()
    leaves = 2**depth
    if spec.discrete:
        k = spec.n_actions
        if init == "median":
            leaf_value = nn.functional.one_hot(torch.randint(k, (leaves,), generator=g), k).to(torch.float64)
        else:
            leaf_value = torch.zeros(leaves, k, dtype=torch.float64)
        kind = "classification"
    else:
        low, high = _bounds(spec)
        finite = torch.isfinite(low) & torch.isfinite(high)
        centre = torch.where(finite, (torch.where(finite, low, 0.0) + torch.where(finite, high, 0.0)) / 2, 0.0)
        if init == "median":
            u = torch.rand(leaves, low.numel(), generator=g, dtype=torch.float64)
            leaf_value = torch.where(finite, torch.where(finite, low, 0.0) + torch.where(finite, high - low, 0.0) * u,
                                     centre)
        else:
            leaf_value = centre.expand(leaves, -1).clone()
        kind = "regression"
    dtype = torch.get_default_dtype()
    leaf_weight = None
    if tree == "linear":  # W x + b with W tiny: b - W mu keeps the leaf's action at the mean state
        half = torch.where(finite, (torch.where(finite, high, 1.0) - torch.where(finite, low, -1.0)) / 2, 1.0)
        slope = LINEAR_START * torch.randn(leaves, half.numel(), d, generator=g, dtype=torch.float64)
        leaf_weight = slope * half[:, None] / s
        leaf_value = leaf_value - (leaf_weight * mu).sum(-1)
        leaf_weight = leaf_weight.to(dtype)
    return ObliqueTree(weight.to(dtype), threshold.to(dtype), leaf_value.to(dtype), kind=kind,
                       feature_names=spec.observation_names, action_names=spec.action_names, leaf_weight=leaf_weight,
                       **({} if leaf_weight is None else {"action_low": spec.action_low, "action_high": spec.action_high}))


@dataclass(frozen=True, eq=False)
class SearchArguments(SearchingArguments):
    """:func:`search`'s arguments, checked once before any work (``ValueError`` naming the first bad
    one, a budget too small for the search included); ``options`` holds the CMA-ES settings.

        >>> args = SearchArguments("cartpole", depth=1, options={"max_env_steps": 10**7})
        >>> args.env.spec.name, args.options.keep_sparsity, args.options.max_env_steps
        ('cartpole', False, 10000000)
    """

    tree: str = "opct"
    depth: int = 1
    init: str = "median"
    starts: int = 3
    init_episodes: int = 20
    test_episodes: int = 100
    options: RefineOptions | dict[str, Any] | None = None

    def __post_init__(self):
        super().__post_init__()
        spec = self.env.spec
        check_int("depth", self.depth, minimum=1, maximum=MAX_DEPTH)
        if self.tree not in KINDS:
            raise ValueError(f"unknown tree kind {self.tree!r}; valid kinds are: {', '.join(KINDS)}")
        if self.tree == "linear" and spec.discrete:
            raise ValueError(f"tree='linear' (linear leaves) computes continuous actions, but {spec.name}'s actions "
                             f"are discrete ({spec.n_actions} choices); use tree='opct' or 'cart'")
        if self.init not in INITS:
            raise ValueError(f"unknown init {self.init!r}; valid inits are: {', '.join(INITS)}")
        check_int("starts", self.starts, minimum=1)
        check_int("init_episodes", self.init_episodes, minimum=1)
        check_int("test_episodes", self.test_episodes, minimum=1)
        options = self.options
        if not isinstance(options, RefineOptions):  # None or a mapping: over search()'s defaults
            options = refine_options({**_option_defaults(), **(options or {})})
        # an axis-parallel (CART) tree stays axis-parallel; an oblique one tilts every split
        object.__setattr__(self, "options", replace(options, keep_sparsity=self.tree == "cart"))
        floor = self.env_step_floor()
        if self.options.max_env_steps is not None and self.options.max_env_steps < floor:
            raise ValueError(
                f"max_env_steps={self.options.max_env_steps:,} is too small for {self.starts} start(s) on "
                f"{spec.name}: the random policy's states, one generation per start and the re-selections may "
                f"take {floor:,} env steps ({spec.max_episode_steps} steps an episode); raise max_env_steps "
                "or lower starts, population, episodes or final_episodes")

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> SearchArguments:
        """From :func:`search`'s keyword arguments (the CMA-ES settings flat, as there); an unknown
        one is refused with the valid ones (a Hydra ``oracle=none`` node's typo).

        >>> SearchArguments.from_kwargs(env="cartpole", population=10, max_env_steps=10**7).options.population
        10
        """
        options = {k: v for k, v in kwargs.items() if k in _option_defaults()}
        own = [f.name for f in fields(cls) if f.name != "options"]
        unknown = sorted(set(kwargs) - set(options) - set(own))
        if unknown:
            raise ValueError(f"unknown search option(s) {', '.join(map(str, unknown))}; its options are: "
                             f"{', '.join(own + list(_option_defaults()))}")
        return cls(options=options, **{name: kwargs[name] for name in own if name in kwargs})

    @property
    def reselection_steps(self) -> int:
        """The most env steps the re-selection among the starts can take (none for one start)."""
        return self.starts * self.options.final_episodes * self.env.spec.max_episode_steps if self.starts > 1 else 0

    @property
    def visited_steps(self) -> int:
        """The most env steps recording the best tree's states before a later start takes (``init="median"``)."""
        return self.options.episodes * self.env.spec.max_episode_steps if self.init == "median" else 0

    def env_step_floor(self) -> int:
        """The least ``max_env_steps`` that pays, in the worst case (every episode to the step limit),
        for the random policy's states, one generation of every start and every re-selection."""
        spec = self.env.spec
        states = torch.zeros(2, spec.observation_dim)
        n_free = free_parameters(start_tree(spec, self.depth, states, tree=self.tree, init=self.init,
                                            generator=torch.Generator().manual_seed(0)), self.options.keep_sparsity)
        per_start = self.options.env_step_floor(spec.max_episode_steps, n_free)
        return (self.init_episodes * spec.max_episode_steps + (self.starts - 1) * self.visited_steps
                + self.starts * per_start + self.reselection_steps)

    def config(self) -> dict[str, Any]:
        """The run's record (:attr:`~torchrl_trees.distillation.DistillResult.config`)."""
        spec = self.env.spec
        config = self.tagged({
            "env": spec.name, "sampler": "direct", "tree": self.tree, "depth": self.depth, "init": self.init,
            "starts": self.starts, "init_episodes": self.init_episodes,
            "final_episodes": self.options.final_episodes, "test_episodes": self.test_episodes,
            "seed": self.seed, "search": asdict(self.options),
        })
        if self.env.kind != "registry":
            config["env_spec"] = {"gym_id": spec.gym_id, "max_episode_steps": spec.max_episode_steps,
                                  "reward_threshold": spec.reward_threshold}
        return config


@dataclass
class SearchResult(DistillResult):
    """The outcome of :func:`search`: a :class:`~torchrl_trees.distillation.DistillResult` without an
    oracle (``oracle_returns``, ``dataset``, ``oracle_queries``, ``fidelity`` are ``None``, ``history``
    is empty), and

    Attributes:
        starts: each start's :class:`~torchrl_trees.refine.RefineResult`, in order.
        best_start: the index of the start whose tree was kept.
        start_returns: with several starts, each start's tree's mean return on the re-selection's
            ``final_episodes`` episodes (``None`` for one start).
    """

    starts: list[RefineResult] = field(default_factory=list)
    best_start: int = 0
    start_returns: list[float] | None = None

    def summary(self) -> dict[str, Any]:
        """The summary of a distilled run (:meth:`DistillResult.summary`), the oracle's fields ``None``,
        with ``best_start``, ``start_returns`` and ``starts`` (each start's refinement summary)."""
        return {**super().summary(), **json_ready({
            "best_start": self.best_start, "start_returns": self.start_returns,
            "starts": [r.summary() for r in self.starts],
        })}


def _option_defaults() -> dict[str, Any]:
    """:func:`search`'s defaults of the :class:`~torchrl_trees.refine.RefineOptions` fields it takes."""
    names = {f.name for f in fields(RefineOptions)} - {"keep_sparsity"}
    return {name: p.default for name, p in inspect.signature(search).parameters.items() if name in names}


def search(
    env,
    *,
    tree: str = "opct",
    depth: int = 1,
    init: str = "median",
    starts: int = 3,
    max_env_steps: int | None = 10_000_000,
    max_seconds: float | None = None,
    generations: int | None = None,
    population: int | None = 20,
    episodes: int = 20,
    sigma: float = 0.5,
    margin: float | None = None,
    finalists: int = 4,
    restarts: bool = True,
    init_episodes: int = 20,
    final_episodes: int = 100,
    test_episodes: int = 100,
    seed: int = 0,
    logger_=None,
    progress: bool = True,
    num_threads: int | None = 1,
    backend: str = "auto",
    search_backend: str = "auto",
) -> SearchResult:
    """Search a tree of depth ``depth`` for mean return on ``env`` directly, without an oracle (DIRECT).

    See the module for the steps. Every argument is checked before any work
    (:class:`SearchArguments`), a budget too small for one generation of every start included.

    Args:
        env: a registry name or any env :func:`~torchrl_trees.envs.resolve_env` accepts.
        tree: ``"opct"`` (oblique splits), ``"cart"`` (axis-parallel splits, which stay so) or ``"linear"`` (oblique
            splits, dense linear leaves; continuous actions).
        depth: tree depth, 1 to :data:`~torchrl_trees.distillation.MAX_DEPTH`.
        init: the start trees, ``"median"`` or ``"random"`` (:func:`start_tree`).
        starts: independent CMA-ES starts; with more than one the best is re-selected on fresh episodes.
        max_env_steps: a hard cap on the search's env steps: the random policy's episodes, every
            start (each gets an equal share of what is left when it begins, so one that ends early
            leaves its rest to the later ones) and the re-selection; the test's are counted apart.
        max_seconds: a wall-time cap on the starts (shared the same way; each start's includes its
            own final re-selection, the re-selection among starts and the test come after it).
        generations: generations per start (``None``: no limit but the budget).
        population, episodes, sigma, margin, finalists, restarts: CMA-ES's settings for every start
            (:func:`~torchrl_trees.refine.refine`'s); ``margin=None`` with ``init="random"`` and
            discrete actions is :data:`ZERO_MARGIN` (the leaves' scores start at zero).
        init_episodes: episodes of the random policy whose states place and scale the start trees.
        final_episodes: fresh episodes of each start's final re-selection and of the one among starts.
        test_episodes: the held-out test (``derive_seed(seed, "test")``: a distilled run's episodes).
        seed: same arguments and seed -> same tree (without ``max_seconds``).
        logger_, progress, num_threads, backend, search_backend: as in
            :func:`~torchrl_trees.distillation.distill` (scalars per start under ``direct/``, a
            progress bar over the starts; ``backend`` runs the test, ``search_backend`` the rest).

    Returns:
        A :class:`SearchResult`; ``result.save(directory)`` writes a run directory like a distilled
        run's, its summary's method ``DIRECT+OPCT``.

    Example:
        >>> result = search("cartpole", depth=1, starts=1, max_env_steps=300_000, population=8,
        ...                 episodes=4, final_episodes=10, test_episodes=10, progress=False)
        >>> result.summary()["sampler"], result.tree.depth, result.oracle_returns is None
        ('direct', 1, True)
        >>> result.env_steps["total"] - result.env_steps["test"] <= 300_000
        True
    """
    args = SearchArguments.from_kwargs(**locals())
    with torch_threads(num_threads):
        return _search(args)


def _search(args: SearchArguments) -> SearchResult:
    """:func:`search` on checked arguments."""
    resolved, options, seed, sink = args.env, args.options, args.seed, args.sink
    spec, action_spec = resolved.spec, resolved.action_spec
    steps = dict.fromkeys(("sampling", "search", "reselection", "test"), 0)
    seconds = dict.fromkeys(steps, 0.0)
    start = time.perf_counter()

    def run(trees: ObliqueTree, episodes: int, seed_: int, record: bool = False, progress: bool = False,
            test: bool = False):  # the search's episodes on args.search, the test's on args.backend
        return evaluate(TreePolicy(trees, action_spec), resolved, episodes=episodes, seed=seed_,
                        record_observations=record, progress=progress,
                        backend=args.backend if test else args.search, num_threads=None)

    # ---- the random policy's states
    t0 = time.perf_counter()
    policy = random_policy(resolved, derive_seed(seed, "direct", "random actions"))
    visited = evaluate(policy, resolved, episodes=args.init_episodes, seed=derive_seed(seed, "direct", "random policy"),
                       record_observations=True, progress=False, backend=episodes_backend(args.search, policy, resolved),
                       num_threads=None)
    random_states = visited.observations
    steps["sampling"] += int(visited.lengths.sum())
    seconds["sampling"] += time.perf_counter() - t0

    # ---- independent starts, each on its share of what is left
    margin = options.margin
    if margin is None and args.init == "random" and spec.discrete:
        margin = ZERO_MARGIN
    results: list[RefineResult] = []
    best: tuple[float, ObliqueTree] | None = None
    bar = progress_bar(args.progress, range(args.starts), unit="start", leave=True, dynamic_ncols=True,
                       desc=f"DIRECT {args.tree.upper()} d={args.depth} {spec.name}")
    for r in bar:
        states = random_states
        if best is not None and args.init == "median":  # and where the best tree so far goes
            t0 = time.perf_counter()
            own = run(best[1], options.episodes, derive_seed(seed, "direct", "visited", r), record=True)
            states = torch.cat([random_states, own.observations])
            steps["sampling"] += int(own.lengths.sum())
            seconds["sampling"] += time.perf_counter() - t0
        generator = torch.Generator().manual_seed(derive_seed(seed, "direct", "init", r))
        tree = start_tree(spec, args.depth, states, tree=args.tree, init=args.init, generator=generator)
        left = args.starts - r
        budget = cap = None
        if options.max_env_steps is not None:
            reserve = (left - 1) * args.visited_steps + args.reselection_steps
            budget = (options.max_env_steps - sum(steps.values()) - reserve) // left
        if options.max_seconds is not None:
            cap = (options.max_seconds - (time.perf_counter() - start)) / left
            if cap <= 0 and results:
                logger.warning("the time cap of %.0f s is spent after %d of %d starts", options.max_seconds, r,
                               args.starts)
                break
            cap = max(cap, 1e-9)  # the first start always runs (its units and final re-selection, at least)
        start_options = replace(options, max_env_steps=budget, max_seconds=cap, margin=margin)
        start_args = RunArguments(resolved, seed=derive_seed(seed, "direct", "start", r), progress=False,
                                  num_threads=None, backend=args.search)
        t0 = time.perf_counter()
        result = _refine(tree, start_args, start_options)
        seconds["search"] += time.perf_counter() - t0
        steps["search"] += result.env_steps
        results.append(result)
        if best is None or result.refined_return > best[0]:
            best = (result.refined_return, result.tree)
        sink.scalars({"direct/start_return": result.start_return, "direct/refined_return": result.refined_return,
                      "direct/generations": len(result.history), "direct/env_steps": sum(steps.values())}, step=r)
        logger.info("start %d: %.2f -> %.2f in %d generations, %d env steps", r, result.start_return,
                    result.refined_return, len(result.history), result.env_steps)
        bar.set_postfix(best=f"{best[0]:.1f}")

    # ---- re-selection among the starts on fresh episodes
    k, selection_return, start_returns = 0, results[0].refined_return, None
    if len(results) > 1:
        t0 = time.perf_counter()
        final = run(ObliqueTree.stack([r.tree for r in results]), options.final_episodes,
                    derive_seed(seed, "direct", "final"))
        means = final.returns.double().mean(-1)
        k = int(means.argmax())
        selection_return, start_returns = float(means[k]), [float(m) for m in means]
        steps["reselection"] = int(final.lengths.sum())
        seconds["reselection"] = time.perf_counter() - t0
    best_tree = results[k].tree

    # ---- the held-out test: a distilled run's test episodes
    t0 = time.perf_counter()
    test = run(best_tree, args.test_episodes, derive_seed(seed, "test"), progress=args.progress,
               record=spec.forward_velocity is not None, test=True)  # a walker's states give its distance
    steps["test"] = int(test.lengths.sum())
    seconds["test"] = time.perf_counter() - t0
    total = time.perf_counter() - start
    steps["total"], seconds["total"] = sum(steps.values()), total
    times = {"fitting": 0.0, "evaluation": seconds["reselection"] + seconds["test"], "labelling": 0.0,
             "sampling": seconds["sampling"], "search": seconds["search"], "total": total}
    out = SearchResult(
        tree=best_tree, selection_return=selection_return, test_returns=test.returns.reshape(-1),
        oracle_returns=None, history=[], dataset=None, oracle_queries=None, times=times, config=args.config(),
        env_spec=spec, env_steps=steps,
        steps_per_second={k_: n / seconds[k_] if n and seconds[k_] > 0 else None for k_, n in steps.items()},
        starts=results, best_start=k, start_returns=start_returns, test_distances=_distances(test, spec),
    )
    sink.scalars({"test/return_mean": out.test_return, **{f"env_steps/{k_}": v for k_, v in steps.items()},
                  **({} if _std(out.test_returns) is None else {"test/return_std": _std(out.test_returns)})},
                 step=len(results))
    sink.text("tree/rules", best_tree.to_text())
    logger.info("DIRECT test return %.2f over %d episodes (start %d of %d kept); %d env steps (%d for the "
                "test) in %.1f s", out.test_return, args.test_episodes, k, len(results), steps["total"],
                steps["test"], total)
    return out
