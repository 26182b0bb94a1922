"""Return-driven refinement: tune a distilled tree's own parameters for mean return with CMA-ES.

Distillation optimises imitation of the oracle, a proxy; :func:`refine` optimises what matters, the
return, starting from the distilled tree. The search space is the tree's real splits (hyperplanes and
thresholds) and its reachable leaves, in units where one step size fits all (see :class:`TreeCodec`);
pass-through nodes stay pass-through, so the refined tree has the same depth and structure. The
optimiser is CMA-ES from the ``cmaes`` package; each generation's population is one ensemble tree,
evaluated on the generation's episodes in one batched rollout.

Evaluation noise is handled four ways:

- common random numbers: within a generation every candidate meets the same initial states (a fresh
  seed per generation, ``derive_seed(seed, "refine", generation)``: a stream of its own, disjoint
  from the selection and test seeds of :func:`torchrl_trees.distillation.distill`);
- an incumbent ("best so far") that is re-evaluated on every generation's episodes; the best candidate
  of a generation becomes a challenger that replaces the incumbent only if it beats it again on the
  next generation's fresh episodes, so the incumbent is never just the luckiest draw;
- a final re-selection among the start tree, the recent incumbents and the search's mean on a larger
  fresh episode set (``final_episodes``): the returned tree is at least as good as the start there;
- a restart of CMA-ES from the incumbent when the library's stopping criteria fire.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from time import perf_counter
from typing import Any

import numpy as np
import torch

from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors.base import fidelity, fidelity_text
from torchrl_trees.collectors.options import check_bool, check_int, check_number
from torchrl_trees.envs import resolve_env
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.native.threads import torch_threads
from torchrl_trees.rollout import SEARCH_BACKENDS, check_backend, evaluate, search_backend
from torchrl_trees.rollout.loop import progress_bar

__all__ = ["GenerationRecord", "RefineOptions", "RefineResult", "RunArguments", "SearchingArguments", "TreeCodec", "free_parameters",
           "refine", "refine_options"]

logger = logging.getLogger(__name__)


class _SafeLogger:
    """Forwards to a ``torchrl.record.loggers`` logger; a failure is logged once and turns it off.

    Results never depend on a logger: a backend that cannot take a call (a missing method, a full
    disk) costs its curves, not the run.
    """

    def __init__(self, logger_):
        self.logger = logger_

    def _call(self, what: str, fn) -> None:
        if self.logger is None:
            return
        try:
            fn(self.logger)
        except Exception as err:  # any backend failure: keep the run, lose the curves
            logger.warning("the %s logger failed on %s (%s: %s); its logging stops here, the "
                           "run's results are unaffected", type(self.logger).__name__, what,
                           type(err).__name__, err)
            self.logger = None

    def scalars(self, scalars: dict[str, float], step: int) -> None:
        def log(lg):
            for name, value in scalars.items():
                lg.log_scalar(name, float(value), step=step)

        self._call("log_scalar", log)

    def text(self, name: str, text: str) -> None:
        def log(lg):
            experiment = getattr(lg, "experiment", None)
            if hasattr(experiment, "add_text"):  # TensorBoard: a monospace block keeps the indentation
                experiment.add_text(name, "    " + text.replace("\n", "\n    "))
                if hasattr(experiment, "flush"):  # torchrl's CSV experiment has none
                    experiment.flush()
            elif hasattr(lg, "log_str"):
                lg.log_str(name, text)

        self._call("text", log)


@dataclass(frozen=True, eq=False)
class RunArguments:
    """The arguments :func:`refine` and :func:`~torchrl_trees.distillation.distill` share (see
    :func:`refine`), checked once when made (``ValueError`` naming the first bad one); ``env`` is
    resolved here, and only here.

        >>> args = RunArguments("cartpole", seed=3, backend="gym")
        >>> args.env.spec.name, args.tagged({"seed": args.seed})
        ('cartpole', {'seed': 3, 'backend': 'gym'})
    """

    env: Any
    seed: int = 0
    logger_: Any = None
    progress: bool = True
    num_threads: int | None = 1
    backend: str = "auto"

    def __post_init__(self):
        object.__setattr__(self, "env", resolve_env(self.env))
        check_int("seed", self.seed)
        check_bool("progress", self.progress)
        check_backend(self.backend, self.env)
        if self.num_threads is not None:
            check_int("num_threads", self.num_threads, minimum=1)

    @functools.cached_property
    def sink(self) -> _SafeLogger:
        """``logger_``, dropped with a warning at its first failure: never fatal to the run."""
        return _SafeLogger(self.logger_)

    def tagged(self, config: dict[str, Any]) -> dict[str, Any]:
        """``config`` with ``backend`` added unless it is ``"auto"`` (a result's record of its run)."""
        return config if self.backend == "auto" else {**config, "backend": self.backend}


@dataclass(frozen=True, eq=False)
class SearchingArguments(RunArguments):
    """:class:`RunArguments` of a run with a search and a test (:func:`~torchrl_trees.distillation.distill`,
    :func:`~torchrl_trees.direct.search`): ``backend`` runs the test, ``search_backend`` the search.
    (:func:`refine` alone runs every episode on ``backend``.)"""

    search_backend: str = "auto"

    def __post_init__(self):
        super().__post_init__()
        if self.search_backend not in SEARCH_BACKENDS:
            raise ValueError(f"search_backend must be one of {SEARCH_BACKENDS}, got {self.search_backend!r} "
                             "('auto': EnvPool where the test steps gymnasium and EnvPool has the env, 'test': "
                             "the test's backend)")
        if self.search_backend not in ("auto", "test"):
            check_backend(self.search_backend, self.env)

    @functools.cached_property
    def search(self) -> str:
        """The backend of the search's episodes (distill's selection, re-selection and refinement;
        DIRECT's starts and re-selection): :func:`~torchrl_trees.rollout.search_backend` of
        ``search_backend`` and ``backend``, the test's."""
        return search_backend(self.search_backend, self.backend, self.env)

    def tagged(self, config: dict[str, Any]) -> dict[str, Any]:
        """:meth:`RunArguments.tagged`, and ``search_backend`` (the resolved :attr:`search`) where it
        is not ``backend``."""
        out = super().tagged(config)
        return out if self.search == self.backend else {**out, "search_backend": self.search}


@dataclass(frozen=True)
class RefineOptions:
    """The settings of one :func:`refine` run (all but the tree, env, seed and display), checked once.

    :func:`torchrl_trees.distillation.distill` takes one as ``refine=`` to refine its selected tree
    before the test, :func:`torchrl_trees.direct.search` as the settings of each of its starts; the
    Hydra node ``refine:`` (``experiment=shallowest``) builds one with :func:`refine_options`. The
    fields are :func:`refine`'s keyword arguments of the same names.

    ``max_env_steps`` is a hard cap on every env step the refinement takes, the final re-selection
    included: a generation starts only if it and the final re-selection fit even if every one of
    their episodes ran to the env's step limit (:meth:`env_step_floor` is the least cap that admits
    one generation).

    >>> RefineOptions(generations=50, sigma=0.3).episodes
    20
    >>> RefineOptions(generations=None)
    Traceback (most recent call last):
    ...
    ValueError: give refinement a budget: generations, max_env_steps and/or max_seconds
    """

    generations: int | None = 100
    max_env_steps: int | None = None
    max_seconds: float | None = None
    population: int | None = None
    episodes: int = 20
    final_episodes: int = 100
    finalists: int = 4
    sigma: float = 0.2
    margin: float | None = None
    keep_sparsity: bool | None = None
    restarts: bool = True

    def __post_init__(self):
        if self.generations is None and self.max_env_steps is None and self.max_seconds is None:
            raise ValueError("give refinement a budget: generations, max_env_steps and/or max_seconds")
        if self.generations is not None:
            check_int("generations", self.generations, minimum=1)
        if self.max_env_steps is not None:
            check_int("max_env_steps", self.max_env_steps, minimum=1)
        if self.max_seconds is not None and check_number("max_seconds", self.max_seconds) <= 0:
            raise ValueError(f"max_seconds must be a positive number, got {self.max_seconds!r}")
        if self.population is not None:
            check_int("population", self.population, minimum=2)
        check_int("episodes", self.episodes, minimum=1)
        check_int("final_episodes", self.final_episodes, minimum=1)
        check_int("finalists", self.finalists, minimum=1)
        if check_number("sigma", self.sigma) <= 0:
            raise ValueError(f"sigma must be a positive number, got {self.sigma!r}")
        if self.margin is not None and check_number("margin", self.margin) <= 0:
            raise ValueError(f"margin must be a positive number, got {self.margin!r}")
        if self.keep_sparsity is not None:
            check_bool("keep_sparsity", self.keep_sparsity)
        check_bool("restarts", self.restarts)

    def env_step_floor(self, max_episode_steps: int, n_free: int) -> int:
        """The most env steps the units, one generation and the final re-selection can take (every
        episode to the step limit ``max_episode_steps``; ``n_free`` free parameters give CMA-ES's
        default population): the least ``max_env_steps`` under which :func:`refine` runs a generation.

        >>> RefineOptions(population=10, episodes=2, final_episodes=5).env_step_floor(200, n_free=7)
        8200
        """
        # cmaes' default population (its eq. 48); a generation also plays the search mean and the incumbent
        pop = self.population if self.population is not None else 4 + int(np.floor(3 * np.log(n_free)))
        # after one generation the final re-selection has at most the start, the mean and a challenger
        return max_episode_steps * (self.episodes + (pop + 2) * self.episodes + 3 * self.final_episodes)


def refine_options(value: RefineOptions | Mapping[str, Any] | None) -> RefineOptions | None:
    """``value`` as :class:`RefineOptions`: an options object, a mapping of its fields, or ``None``.

    A mapping is the Hydra ``refine:`` node; an unknown key is refused with the valid ones.

    >>> refine_options({"generations": 30}).generations
    30
    >>> refine_options(None) is None
    True
    """
    if value is None or isinstance(value, RefineOptions):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(f"refine must be RefineOptions, a mapping of its fields or None, got {value!r}")
    names = [f.name for f in fields(RefineOptions)]
    unknown = sorted(set(value) - set(names))
    if unknown:
        raise ValueError(f"unknown refine option(s) {', '.join(map(str, unknown))}; its options are: "
                         f"{', '.join(names)}")
    return RefineOptions(**value)


@dataclass
class GenerationRecord:
    """One generation of :func:`refine`; returns are means over the generation's episodes.

    Attributes:
        generation: index (from 0, counted across restarts).
        best_return / mean_return: best and mean over the population's samples.
        search_mean_return: the return of the CMA-ES mean (the search's current centre).
        incumbent_return: the incumbent (after this generation's challenge) on these episodes.
        sigma: CMA-ES step size after the update.
        restart: how many restarts happened before this generation.
        env_steps: environment steps so far (all candidates, all generations).
        wall_time: seconds since the refinement started.
        fidelity: with an ``oracle``, the best sample's agreement with it on the states its episodes
            of this generation visited (:func:`~torchrl_trees.collectors.fidelity`), else ``None``.
    """

    generation: int
    best_return: float
    mean_return: float
    search_mean_return: float
    incumbent_return: float
    sigma: float
    restart: int
    env_steps: int
    wall_time: float
    fidelity: dict[str, Any] | None = None


@dataclass
class RefineResult:
    """The outcome of :func:`refine`.

    Attributes:
        tree: the refined tree (a single tree, same depth and pass-through structure as the start).
        refined_return: its mean return on the final re-selection episodes (``final_episodes``
            episodes seeded ``derive_seed(seed, "refine", "final")``).
        start_return: the start tree's mean return on the same episodes (``<= refined_return``).
        history: one :class:`GenerationRecord` per generation.
        env_steps: environment steps spent, the final re-selection included.
        wall_time: seconds.
        config: the arguments of the run.
    """

    tree: ObliqueTree
    refined_return: float
    start_return: float
    history: list[GenerationRecord]
    env_steps: int
    wall_time: float
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def improved(self) -> bool:
        """Whether the returned tree differs from (and so beat) the start tree."""
        return self.refined_return > self.start_return

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary (no tensors)."""
        return {
            "refined_return": self.refined_return, "start_return": self.start_return,
            "generations": len(self.history), "env_steps": self.env_steps,
            "wall_time": self.wall_time, "n_parameters": int(self.tree.n_parameters()),
            "history": [asdict(h) for h in self.history], "config": self.config,
        }


class TreeCodec:
    """Maps a tree's free parameters to a flat vector in normalised units, and back.

    Free parameters are those of the reachable real splits (``w != 0``) and of the reachable leaves;
    pass-through (constant) nodes and unreachable parts stay as they are. Units:

    - a split ``w·x > t`` is written in standardised observations ``z = (x - mu) / s`` as
      ``u·z > b`` with ``u = (w * s) / |w * s|`` (a unit vector) and ``b = (t - w·mu) / |w * s|``, so
      a step of ``sigma`` tilts a hyperplane by about ``sigma`` radians or shifts it by ``sigma``
      standard deviations of the visited states. Decoding restores the node's original ``|w * s|``.
      With ``keep_sparsity`` only the non-zero weights are free (an axis-parallel split stays
      axis-parallel and only its threshold moves); a split with a single free weight has only its
      threshold free (its weight would only rescale the rule).
    - a regression leaf ``v`` as ``(v - c) / h`` with ``c, h`` the centre and half-width of the
      action bounds (``0, 1`` when unbounded); decoded values are clipped to the bounds, which does
      not change the acted action.
    - a linear leaf ``b + W x`` (``tree.leaf_weight``) as its action at the visited mean,
      ``(b + W·mu - c) / h`` (not clipped: the tree clips its output), and each **non-zero** weight
      as ``W_kj s_j / h_k``, so a step of ``sigma`` moves action ``k`` by ``sigma`` half-widths per
      standard deviation of feature ``j``; zero weights stay zero (a leaf keeps its sparse support),
      whatever ``keep_sparsity`` says.
    - a classification leaf as ``K`` scores starting at ``margin * one_hot(action)``; the argmax acts,
      so a leaf changes its action when noise overcomes the margin. Decoded leaves keep their original
      scores where the action is unchanged and become one-hot scores of the new action otherwise.

    Args:
        tree: a single :class:`ObliqueTree`.
        obs_mean / obs_std: ``[D]`` statistics of the visited observations (a zero std counts as 1).
        action_low / action_high: ``[K]`` bounds of a regression tree's action, or ``None``.
        margin: the classification leaves' starting margin.
        keep_sparsity: keep zero weights at zero.

    Example:
        >>> tree = ObliqueTree(torch.tensor([[2.0, 1.0]]), torch.tensor([1.0]),
        ...                    torch.tensor([[0.5], [-0.5]]), kind="regression")
        >>> codec = TreeCodec(tree, torch.zeros(2), torch.ones(2), torch.tensor([-1.0]),
        ...                   torch.tensor([1.0]))
        >>> codec.x0.shape                     # 2 weights + 1 threshold + 2 leaves
        (5,)
        >>> back = codec.decode_one(codec.x0)
        >>> torch.allclose(back.weight, tree.weight), torch.allclose(back.threshold, tree.threshold)
        (True, True)
        >>> linear = ObliqueTree(tree.weight, tree.threshold, tree.leaf_value, kind="regression",
        ...                      leaf_weight=torch.tensor([[[0.0, 0.3]], [[-1.0, 0.0]]]))
        >>> TreeCodec(linear, torch.zeros(2), torch.ones(2)).x0.shape     # and 2 non-zero leaf weights
        (7,)
    """

    def __init__(self, tree: ObliqueTree, obs_mean: torch.Tensor, obs_std: torch.Tensor,
                 action_low: torch.Tensor | None = None, action_high: torch.Tensor | None = None,
                 *, margin: float = 0.25, keep_sparsity: bool = False):
        if not isinstance(tree, ObliqueTree) or len(tree.ensemble_shape):
            raise ValueError("TreeCodec needs a single ObliqueTree (select one member with tree[e])")
        self.tree = tree
        f64 = torch.float64
        weight, threshold = tree.weight.detach().to(f64), tree.threshold.detach().to(f64)
        leaf_value = tree.leaf_value.detach().to(f64)
        self.mu = obs_mean.detach().to(f64).reshape(-1)
        std = obs_std.detach().to(f64).reshape(-1)
        self.s = torch.where(std > 1e-8 * (1 + self.mu.abs()), std, torch.ones_like(std))
        real, _, reach_leaf = tree._reachable()
        self.nodes = torch.nonzero(real).reshape(-1)  # reachable real splits
        w = weight[self.nodes]  # [Nr, D]
        a = w * self.s
        self.norm = a.norm(dim=-1)  # [Nr]
        free = (w != 0) if keep_sparsity else torch.ones_like(w, dtype=torch.bool)
        free &= (free.sum(-1, keepdim=True) > 1)  # one free weight would only rescale the rule
        self.free = free
        self.u0 = a / self.norm.unsqueeze(-1)
        b0 = (threshold[self.nodes] - (w * self.mu).sum(-1)) / self.norm
        # leaves: each leaf takes the value of the reachable leaf it stands for (through pass-throughs)
        self.leaves = torch.nonzero(reach_leaf).reshape(-1)  # reachable leaves
        rep = self._representatives(weight, threshold, tree.depth)
        position = {int(leaf): i for i, leaf in enumerate(self.leaves)}
        self.rep_pos = torch.tensor([position[int(r)] for r in rep])  # [L] -> index into leaves
        self.kind, self.n_outputs = tree.kind, tree.n_outputs
        self.leaf_value = leaf_value
        self.low = self.high = None
        if tree.kind == "regression":
            if action_low is not None and action_high is not None:
                self.low = action_low.detach().to(f64).reshape(-1)
                self.high = action_high.detach().to(f64).reshape(-1)
                self.centre, self.half = (self.high + self.low) / 2, (self.high - self.low) / 2
            else:
                self.centre = torch.zeros(self.n_outputs, dtype=f64)
                self.half = torch.ones(self.n_outputs, dtype=f64)
            l0 = (self._clip(leaf_value[self.leaves]) - self.centre) / self.half
        else:
            self.actions0 = leaf_value.argmax(-1)  # [L]
            l0 = margin * torch.nn.functional.one_hot(self.actions0[self.leaves], self.n_outputs).to(f64)
        self.n_weights = int(free.sum())
        self.slope = None if tree.leaf_weight is None else tree.leaf_weight.detach().to(f64)  # [L, K, D]
        omega0 = l0.new_zeros(0)
        if self.slope is not None:
            slope = self.slope[self.leaves]  # [Lr, K, D]
            self.slope_free = slope != 0
            at_mean = leaf_value[self.leaves] + (slope * self.mu).sum(-1)
            l0 = (at_mean - self.centre) / self.half
            omega0 = (slope * self.s / self.half.unsqueeze(-1))[self.slope_free]
        self.n_leaf_values = int(l0.numel())
        self.x0 = torch.cat([self.u0[free], b0, l0.reshape(-1), omega0]).numpy()

    @staticmethod
    def _representatives(weight, threshold, depth) -> list[int]:
        """For each leaf, the reachable leaf whose value it carries (constant nodes redirect)."""
        n = 2**depth - 1
        constant = ~(weight != 0).any(-1)
        out = []
        for leaf in range(2**depth):
            node, bits = 0, [(leaf >> (depth - 1 - k)) & 1 for k in range(depth)]
            for bit in bits:
                right = bool(threshold[node] < 0) if constant[node] else bool(bit)
                node = 2 * node + 1 + right
            out.append(node - n)
        return out

    @property
    def dim(self) -> int:
        """Length of the parameter vector."""
        return int(self.x0.shape[0])

    def _split(self, x: torch.Tensor):
        """Split weights, thresholds, leaves ``[P, Lr, K]`` and linear-leaf weights of ``x [P, dim]``."""
        nw, nr, nl = self.n_weights, self.nodes.numel(), self.n_leaf_values
        leaves = x[:, nw + nr : nw + nr + nl].reshape(x.shape[0], -1, self.n_outputs)
        return x[:, :nw], x[:, nw : nw + nr], leaves, x[:, nw + nr + nl :]

    def _splits(self, x: torch.Tensor):
        """Weights ``[P, n, D]`` and thresholds ``[P, n]`` for parameter vectors ``x [P, dim]``."""
        uw, b, _, _ = self._split(x)
        p = x.shape[0]
        u = self.u0.expand(p, -1, -1).clone()
        u[:, self.free] = uw
        w = self.norm.unsqueeze(-1) * u / self.s
        t = self.norm * b + (w * self.mu).sum(-1)
        weight = self.tree.weight.detach().to(x.dtype).expand(p, -1, -1).clone()
        threshold = self.tree.threshold.detach().to(x.dtype).expand(p, -1).clone()
        weight[:, self.nodes] = w
        threshold[:, self.nodes] = t
        return weight, threshold

    def _clip(self, value: torch.Tensor) -> torch.Tensor:
        """Regression leaf values clipped to the action bounds (where there are bounds)."""
        return value if self.low is None else value.clamp(self.low, self.high)

    def _linear_leaves(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Biases ``[P, L, K]`` and weights ``[P, L, K, D]`` of linear leaves for ``x [P, dim]``."""
        _, _, leaves, omega = self._split(x)
        p = x.shape[0]
        slope = self.slope[self.leaves].expand(p, -1, -1, -1).clone()
        slope[:, self.slope_free] = omega
        slope = slope * self.half.unsqueeze(-1) / self.s
        bias = self.centre + self.half * leaves - (slope * self.mu).sum(-1)
        return bias[:, self.rep_pos], slope[:, self.rep_pos]

    def _leaf_values(self, x: torch.Tensor, keep_scores: bool) -> torch.Tensor:
        _, _, leaves, _ = self._split(x)
        if self.kind == "regression":
            return self._clip(self.centre + self.half * leaves)[:, self.rep_pos]
        action = leaves.argmax(-1)[:, self.rep_pos]  # [P, L]
        onehot = torch.nn.functional.one_hot(action, self.n_outputs).to(x.dtype)
        if not keep_scores:
            return onehot
        same = (action == self.actions0).unsqueeze(-1)
        return torch.where(same, self.leaf_value, onehot)

    def decode(self, x: np.ndarray, *, keep_scores: bool = False) -> ObliqueTree:
        """Parameter vectors ``[P, dim]`` -> an ensemble tree of ``P`` members (for evaluation;
        ``keep_scores``: as :meth:`decode_one`)."""
        x = torch.as_tensor(np.asarray(x, dtype=np.float64)).reshape(-1, self.dim)
        weight, threshold = self._splits(x)
        dtype = self.tree.weight.dtype
        if self.slope is None:
            leaf_value, leaf_weight = self._leaf_values(x, keep_scores), None
        else:
            leaf_value, leaf_weight = self._linear_leaves(x)
            leaf_weight = leaf_weight.to(dtype)
        return ObliqueTree(weight.to(dtype), threshold.to(dtype), leaf_value.to(dtype), leaf_weight=leaf_weight,
                           **self.tree._meta())

    def decode_one(self, x: np.ndarray) -> ObliqueTree:
        """One parameter vector ``[dim]`` -> a single tree (classification leaves keep their scores
        where the action did not change)."""
        return self.decode(np.reshape(x, (1, self.dim)), keep_scores=True)[0]


def _keep_sparsity(tree: ObliqueTree, keep_sparsity: bool | None) -> bool:
    """``keep_sparsity``, or when ``None`` whether every real split is axis-parallel (a CART tree)."""
    if keep_sparsity is not None:
        return keep_sparsity
    real, _, _ = tree._reachable()
    return bool(real.any()) and bool(((tree.weight != 0).sum(-1)[real] == 1).all())


def free_parameters(tree: ObliqueTree, keep_sparsity: bool | None = None) -> int:
    """How many parameters :func:`refine` would tune in ``tree`` (it needs at least 2): the free
    split weights, the real splits' thresholds, each reachable leaf's ``K`` values (or class
    scores) and, for linear leaves, their non-zero weights (:class:`TreeCodec`).

    >>> constant = ObliqueTree(torch.zeros(1, 3), torch.zeros(1), torch.ones(2, 1), kind="regression")
    >>> free_parameters(constant)     # a pass-through root: one leaf value is all there is
    1
    """
    keep = _keep_sparsity(tree, keep_sparsity)
    return TreeCodec(tree, torch.zeros(tree.n_features), torch.ones(tree.n_features), keep_sparsity=keep).dim


def refine(
    tree: ObliqueTree,
    env,
    *,
    generations: int | None = 100,
    max_env_steps: int | None = None,
    max_seconds: float | None = None,
    seed: int = 0,
    population: int | None = None,
    episodes: int = 20,
    final_episodes: int = 100,
    finalists: int = 4,
    sigma: float = 0.2,
    margin: float | None = None,
    keep_sparsity: bool | None = None,
    restarts: bool = True,
    logger_=None,
    progress: bool = True,
    num_threads: int | None = 1,
    backend: str = "auto",
    oracle=None,
) -> RefineResult:
    """Tune ``tree``'s splits and leaves for mean return on ``env`` with CMA-ES.

    Args:
        tree: a single :class:`ObliqueTree` for ``env`` (e.g. ``distill(...).tree``).
        env: a registry name or any env :func:`torchrl_trees.envs.resolve_env` accepts.
        generations: stop after this many generations (``None``: no limit).
        max_env_steps: a hard cap on the environment steps of the whole refinement, the units'
            episodes and the final re-selection included: a generation starts only if it and the
            final re-selection fit even with every episode at the env's step limit, so
            ``result.env_steps <= max_env_steps`` always (a cap below
            :meth:`RefineOptions.env_step_floor` is refused: not even one generation would fit).
        max_seconds: a wall-time cap, the final re-selection included: the first generation
            starts if the cap has not passed, each later one only if it and the final re-selection
            still fit, by the estimate of the last generation (its seconds, and its seconds per env
            step for the final's steps), so a run ends by the cap up to that estimate's error (a
            time budget makes the result depend on the machine's speed; the other two do not).
        seed: makes the run reproducible (same arguments and seed -> same tree, without
            ``max_seconds``). Episode seeds are ``derive_seed(seed, "refine", ...)``.
        population: CMA-ES population size (``None``: the library's ``4 + 3 ln(dim)``).
        episodes: episodes per candidate and generation (the same for all candidates).
        final_episodes: fresh episodes for the final re-selection among the start tree, the last
            ``finalists`` incumbents and the search mean.
        finalists: how many of the most recent incumbents enter the final re-selection.
        sigma: initial CMA-ES step size, in the normalised units of :class:`TreeCodec`.
        margin: starting score margin of classification leaves (``None``: ``2.5 * sigma``, so that
            a leaf's action flips in a few percent of the candidates).
        keep_sparsity: keep zero weights at zero (``None``: when every real split is axis-parallel,
            as in a CART tree, so that it stays axis-parallel). An oblique tree whose splits happen
            to be axis-parallel (a depth-1 OPCT tree ``velocity <= t``) would then only move its
            thresholds: pass ``False`` to let them tilt (``distill`` passes what its fitter grew).
        restarts: restart CMA-ES from the incumbent when its stopping criteria fire.
        logger_: a ``torchrl.record.loggers`` logger or ``None`` (scalars under ``refine/``); its
            first failure is logged and turns it off, never fatal to the run.
        progress: show a progress bar over generations.
        num_threads: torch intra-op threads during the run (restored afterwards; ``None``: leave as
            is). The work is many small tensor ops, for which one thread is fastest.
        backend: the env backend of every evaluation (see :func:`~torchrl_trees.rollout.evaluate`).
        oracle: the policy ``tree`` was distilled from (optional; it changes nothing in the search):
            each generation's record then has its best sample's :attr:`GenerationRecord.fidelity`.

    The settings from ``generations`` to ``restarts`` are :class:`RefineOptions`'s fields, checked
    by it before any work: ``refine(tree, env, seed=s, **dataclasses.asdict(options))``; ``env``,
    ``seed`` and the last four by :class:`RunArguments`.

    Returns:
        A :class:`RefineResult`; ``result.tree`` is a valid hard tree of ``tree``'s depth, with the
        same pass-through nodes, and ``result.refined_return >= result.start_return``.

    Example:
        >>> from torchrl_trees.distillation import distill
        >>> from torchrl_trees.oracles import load_oracle
        >>> start = distill(load_oracle("mountaincar"), "mountaincar", depth=1, progress=False).tree  # doctest: +SLOW
        >>> result = refine(start, "mountaincar", generations=30, progress=False)                   # doctest: +SLOW
        >>> result.refined_return >= result.start_return, result.tree.depth                         # doctest: +SLOW
        (True, 1)
    """
    values = locals()  # the parameters but the tree and oracle are the fields of these two, which check them
    options = RefineOptions(**{f.name: values[f.name] for f in fields(RefineOptions)})
    args = RunArguments(**{f.name: values[f.name] for f in fields(RunArguments)})
    spec = args.env.spec
    if not isinstance(tree, ObliqueTree):
        raise TypeError(f"tree must be an ObliqueTree, got {type(tree).__name__}")
    if len(tree.ensemble_shape):
        raise ValueError(f"refine needs a single tree; got an ensemble of shape "
                         f"{tuple(tree.ensemble_shape)}: select one member with tree[e]")
    if tree.n_features != spec.observation_dim:
        raise ValueError(f"the tree reads {tree.n_features} features but {spec.name} observations "
                         f"have {spec.observation_dim}")
    TreePolicy(tree, args.env.action_spec)  # checks kind and the number of outputs against the env
    n_free = free_parameters(tree, keep_sparsity)
    if n_free < 2:
        raise ValueError(f"the tree has {n_free} free parameter(s) and CMA-ES needs at least 2: "
                         "a deeper tree, or keep_sparsity=False, gives it more")
    floor = options.env_step_floor(spec.max_episode_steps, n_free)
    if max_env_steps is not None and max_env_steps < floor:
        raise ValueError(f"max_env_steps={max_env_steps:,} cannot pay for one generation: the units, one "
                         f"generation and the final re-selection may take {floor:,} env steps on {spec.name} "
                         f"({spec.max_episode_steps} steps an episode); raise max_env_steps or lower "
                         "population, episodes or final_episodes")
    with torch_threads(num_threads):
        return _refine(tree, args, options, oracle=oracle)


def _refine(tree: ObliqueTree, args: RunArguments, options: RefineOptions, oracle=None) -> RefineResult:
    """:func:`refine` on checked arguments, in the caller's threads (``distill`` refines with its own)."""
    spec, action_spec, seed, sink = args.env.spec, args.env.action_spec, args.seed, args.sink
    config = args.tagged({"env": spec.name, "seed": seed, **asdict(options)})
    keep_sparsity = _keep_sparsity(tree, options.keep_sparsity)
    episodes = options.episodes
    start = perf_counter()
    env_steps = 0

    def run(trees: ObliqueTree, n_episodes: int, purpose, record: bool = False):
        nonlocal env_steps
        result = evaluate(TreePolicy(trees, action_spec), args.env, episodes=n_episodes,
                          seed=derive_seed(seed, "refine", purpose), record_observations=record,
                          progress=False, backend=args.backend, num_threads=None)  # refine's holds
        env_steps += int(result.lengths.sum())
        return result

    # ---- units: the start tree's visited states
    scale = run(tree, episodes, "scale", record=True)
    visited = scale.observations.double()
    bounds = (torch.tensor(spec.action_low), torch.tensor(spec.action_high)) if not spec.discrete else (None, None)
    margin = options.margin if options.margin is not None else 2.5 * options.sigma
    codec = TreeCodec(tree, visited.mean(0), visited.std(0), *bounds, margin=margin,
                      keep_sparsity=keep_sparsity)

    # imported here, not with the module: cmaes imports scipy.stats (~0.6 s of every run's start)
    from cmaes import CMA

    def make_cma(mean: np.ndarray, restart: int) -> CMA:
        return CMA(mean=mean.copy(), sigma=options.sigma, population_size=options.population,
                   seed=derive_seed(seed, "refine", "cma", restart))

    # ---- generations
    restart = 0
    cma = make_cma(codec.x0, restart)
    pop = cma.population_size
    incumbent, challenger = codec.x0.copy(), None
    incumbents = [incumbent]
    history: list[GenerationRecord] = []
    bar = progress_bar(args.progress, total=options.generations, desc=f"refine {spec.name} d={tree.depth}",
                       unit="gen", leave=True, dynamic_ncols=True)

    def finalists() -> list[np.ndarray]:
        """The final re-selection's candidates, each once, in order: the start tree first."""
        pool = [codec.x0, *incumbents[-options.finalists:], cma.mean.copy(), challenger]
        return list({x.tobytes(): x for x in pool if x is not None}.values())

    def time_left() -> bool:
        """Whether the time cap admits another generation (see ``max_seconds``)."""
        if options.max_seconds is None:
            return True
        elapsed = perf_counter() - start
        if not history:
            return elapsed < options.max_seconds
        # at the last generation's seconds per candidate and per env step; the final's candidates
        # (one more than now at most: a new challenger) each play final_episodes as long as the
        # longest mean episode of the start tree and the last generation's search mean, incumbent and challenger
        generation = last_seconds / len(members) * (pop + 2 + (challenger is not None))
        final = last_seconds / last_steps * (len(finalists()) + 1) * options.final_episodes * last_length
        return elapsed + generation + final <= options.max_seconds

    def steps_left() -> bool:
        """Whether the env-step cap admits another generation and the final re-selection after it,
        with every episode at the step limit: the next generation plays ``pop`` samples, the mean,
        the incumbent and the challenger; the final after it at most the start, the recent
        incumbents (one more if the challenger wins), the mean and a new challenger."""
        if options.max_env_steps is None:
            return True
        generation = (pop + 2 + (challenger is not None)) * episodes * max_length
        pool = {x.tobytes() for x in (codec.x0, *incumbents[-options.finalists:], challenger) if x is not None}
        final = (len(pool) + 2) * options.final_episodes * max_length
        return env_steps + generation + final <= options.max_env_steps

    g, start_length, max_length = 0, float(scale.lengths.double().mean()), spec.max_episode_steps
    while ((options.generations is None or g < options.generations) and steps_left() and time_left()):
        t0, steps0 = perf_counter(), env_steps
        samples = [cma.ask() for _ in range(pop)]
        members = [*samples, cma.mean.copy(), incumbent] + ([challenger] if challenger is not None else [])
        trees = codec.decode(np.stack(members))
        result = run(trees, episodes, g, record=oracle is not None)
        returns = result.returns.double().mean(-1).numpy()
        agreement = None
        if oracle is not None:  # the best sample, on the states of its episodes
            best = int(returns[:pop].argmax())
            agreement = fidelity(TreePolicy(trees[best], action_spec), oracle, result.member_observations(best), spec)
        cma.tell([(x, -float(r)) for x, r in zip(samples, returns[:pop], strict=True)])
        incumbent_return = float(returns[pop + 1])
        if challenger is not None and returns[pop + 2] > incumbent_return:
            incumbent, incumbent_return = challenger, float(returns[pop + 2])
            incumbents.append(incumbent)
        k = int(returns[: pop + 1].argmax())
        challenger = members[k] if returns[k] > incumbent_return else None
        record = GenerationRecord(
            generation=g, best_return=float(returns[:pop].max()), mean_return=float(returns[:pop].mean()),
            search_mean_return=float(returns[pop]), incumbent_return=incumbent_return,
            sigma=float(cma._sigma),  # cmaes keeps the step size private and offers no getter
            restart=restart, env_steps=env_steps,
            wall_time=perf_counter() - start, fidelity=agreement,
        )
        history.append(record)
        scalars = {
            "refine/best_return": record.best_return, "refine/mean_return": record.mean_return,
            "refine/search_mean_return": record.search_mean_return,
            "refine/incumbent_return": record.incumbent_return, "refine/sigma": record.sigma,
            "refine/env_steps": env_steps, "time/refine": record.wall_time,
            **{f"refine/fidelity_{k}": v for k, v in (agreement or {}).items() if k != "states"},
        }
        sink.scalars({k: v for k, v in scalars.items() if v is not None}, step=g)
        logger.info("generation %d: best %.2f, mean %.2f, incumbent %.2f, sigma %.3g%s",
                    g, record.best_return, record.mean_return, record.incumbent_return, record.sigma,
                    "" if agreement is None else f"; best sample's {fidelity_text(agreement)}")
        last_seconds, last_steps = perf_counter() - t0, env_steps - steps0
        last_length = max(start_length, float(result.lengths[pop:].double().mean(-1).max()))
        bar.update(1)
        bar.set_postfix(incumbent=f"{incumbent_return:.1f}", sigma=f"{record.sigma:.3g}")
        g += 1
        if options.restarts and cma.should_stop():
            restart += 1
            cma = make_cma(incumbent, restart)
            challenger = None
    bar.close()
    if not history and options.max_env_steps is not None and not steps_left():
        logger.warning("max_env_steps=%d leaves no room for a generation (%d env steps spent on the units; a "
                       "generation and the final re-selection may take %d more): the start tree is kept",
                       options.max_env_steps, env_steps,
                       (pop + 2) * episodes * max_length + 3 * options.final_episodes * max_length)

    # ---- final re-selection on fresh episodes (the start tree itself is the first candidate)
    trees = [tree, *(codec.decode_one(x) for x in finalists()[1:])]
    final = run(ObliqueTree.stack(trees), options.final_episodes, "final").returns.double().mean(-1)
    k = int(final.argmax())  # the first maximum: the start tree wins ties
    best_tree = trees[k]
    wall = perf_counter() - start
    out = RefineResult(tree=best_tree, refined_return=float(final[k]), start_return=float(final[0]),
                       history=history, env_steps=env_steps, wall_time=wall, config=config)
    sink.scalars({"refine/start_return": out.start_return, "refine/refined_return": out.refined_return},
                 step=len(history))
    logger.info("refined %s: %.2f -> %.2f on %d fresh episodes (%d generations, %d env steps, %.1f s)",
                spec.name, out.start_return, out.refined_return, options.final_episodes, len(history),
                env_steps, wall)
    return out
