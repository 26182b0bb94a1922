"""ITER's collector: the best tree so far generates observations, the oracle labels them (Algorithm 1)."""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import ReplayBuffer

from torchrl_trees.collectors.base import SamplerBase, as_samples, label
from torchrl_trees.collectors.episodes import EpisodeSampler
from torchrl_trees.collectors.options import SamplerOptions, check_bool, check_int, check_positive
from torchrl_trees.envs import EnvSpec, resolve_env
from torchrl_trees.envs.actions import check_action

__all__ = ["IterOptions", "IterativeSampler"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class IterOptions(SamplerOptions):
    """ITER (Algorithm 1): oracle episodes first, then the best tree's visits, relabelled.

    Args:
        n_base: ``n_b``, initial samples from the oracle's own episodes.
        n_samp: samples added per iteration, drawn from the best tree's evaluation episodes.
        iterations: ``I_max``; the loop runs iterations ``0 .. I_max``.
        only_disagreements: the paper's variant that adds only samples where tree and oracle disagree.

    >>> IterOptions(n_base=2000, iterations=2)
    IterOptions(n_base=2000, n_samp=1000, iterations=2, only_disagreements=False)
    >>> IterOptions().capacity
    30000
    """

    name: ClassVar[str] = "iter"
    n_base: int = 20_000
    n_samp: int = 1_000
    iterations: int = 10
    only_disagreements: bool = False

    def __post_init__(self):
        check_positive(n_base=self.n_base, n_samp=self.n_samp)
        check_int("iterations", self.iterations, minimum=0)
        check_bool("only_disagreements", self.only_disagreements)

    @property
    def capacity(self) -> int:
        """The largest dataset the run can reach: ``n_base + iterations * n_samp``."""
        return self.n_base + self.iterations * self.n_samp

    def check(self, spec: EnvSpec, *, eval_episodes: int) -> None:
        available = eval_episodes * spec.max_episode_steps
        if self.n_samp > available:
            raise ValueError(
                f"n_samp={self.n_samp} exceeds the observations one evaluation can yield "
                f"({eval_episodes} episodes x {spec.max_episode_steps} steps = {available}); "
                "lower n_samp or raise eval_episodes"
            )

    def initial_data(self, oracle, env, *, seed, replay_buffer) -> EpisodeSampler:
        return EpisodeSampler(oracle, env, n_samples=self.n_base, seed=seed, replay_buffer=replay_buffer)

    def iteration_data(self, oracle, env, *, seed, replay_buffer) -> IterativeSampler:
        return IterativeSampler(oracle, n_samp=self.n_samp, only_disagreements=self.only_disagreements,
                                seed=seed, replay_buffer=replay_buffer, env=env.spec)


class IterativeSampler(SamplerBase):
    """A collector whose policy is swapped every ITER iteration for the best tree so far.

    It never rolls out by itself: the observations are those the best tree visited during its
    evaluation episodes, which the distillation loop hands over with :meth:`update_policy` (reusing them
    costs no extra environment steps). Each batch drawn is ``n_samp`` of them chosen uniformly at random
    without replacement (lines 10-11 of Algorithm 1), relabelled by the oracle; when the episodes
    visited fewer, all of them (a warning, once per sampler, says so).

    Args:
        oracle: deterministic actor, ``"observation"`` -> ``"action"``.
        n_samp: samples per iteration.
        only_disagreements: the paper's variant: of the ``n_samp`` chosen observations keep only those
            where the tree's action differs from the oracle's (by more than ``action_atol`` for
            continuous actions), so a batch may hold fewer than ``n_samp`` samples.
        action_atol: tolerance for "differs" on continuous actions.
        seed: seeds the random choice.
        env: optional, what :func:`~torchrl_trees.envs.resolve_env` accepts (or an ``EnvSpec``):
            labels and the tree's actions are then checked and compared as indices (discrete) or
            floats, whatever encoding the oracle and the tree write (index or one-hot).

    Example:
        >>> from torchrl_trees import TreePolicy, evaluate, fit_opct, load_oracle, make_env
        >>> x = torch.randn(500, 4, generator=torch.Generator().manual_seed(0))
        >>> tree = fit_opct(x, (x[:, 2] > 0).long(), depth=1, n_classes=2, seed=0)[0]
        >>> policy = TreePolicy(tree, make_env("cartpole"))            # the best tree so far
        >>> visited = evaluate(policy, "cartpole", episodes=5, seed=0, progress=False).observations
        >>> sampler = IterativeSampler(load_oracle("cartpole"), n_samp=50, seed=0)
        >>> sampler.update_policy(policy, visited, iteration=1)
        >>> batch = next(iter(sampler))        # 50 of the visited observations, relabelled by the oracle
        >>> batch["observation"].shape, batch["iteration"].unique().tolist()
        (torch.Size([50, 4]), [1])
    """

    def __init__(
        self,
        oracle: TensorDictModuleBase,
        *,
        n_samp: int,
        only_disagreements: bool = False,
        action_atol: float = 0.0,
        seed: int = 0,
        replay_buffer: ReplayBuffer | None = None,
        env=None,
    ):
        self.spec = None if env is None else env if isinstance(env, EnvSpec) else resolve_env(env).spec
        self.n_samp = check_int("n_samp", n_samp, minimum=1)
        self.generator = torch.Generator()
        super().__init__(oracle, seed=seed, frames_per_batch=n_samp, replay_buffer=replay_buffer)  # endless
        self.only_disagreements = bool(only_disagreements)
        self.action_atol = float(action_atol)
        self.policy: TensorDictModuleBase | None = None
        self.observations: torch.Tensor | None = None
        self.iteration = 0
        self.warned = False  # the "fewer visited states than n_samp" warning, once

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Restart the random choice from ``seed``."""
        self.generator.manual_seed(int(seed))
        return super().set_seed(seed)

    def state_dict(self) -> OrderedDict:
        return OrderedDict(**super().state_dict(), generator=self.generator.get_state())

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        super().load_state_dict(state_dict)
        self.generator.set_state(state_dict["generator"])

    def update_policy(
        self, policy: TensorDictModuleBase, observations: torch.Tensor, *, iteration: int
    ) -> None:
        """Swap in ``policy`` (the best tree so far) with the observations ``[N, D]`` it visited."""
        if observations.ndim != 2 or observations.shape[0] == 0:
            raise ValueError(f"expected visited observations [N > 0, D], got {tuple(observations.shape)}")
        self.policy, self.observations, self.iteration = policy, observations, int(iteration)

    @torch.no_grad()
    def _disagree(self, obs: torch.Tensor, oracle_action: torch.Tensor) -> torch.Tensor:
        td = TensorDict(observation=obs, batch_size=obs.shape[:1])
        tree_action = self.policy(td)["action"]
        if self.spec is not None:
            tree_action = check_action(self.spec, tree_action, obs.shape[:1])
        if tree_action.is_floating_point():
            diff = (tree_action - oracle_action).abs()
            return (diff > self.action_atol).reshape(obs.shape[0], -1).any(-1)
        return (tree_action != oracle_action).reshape(obs.shape[0], -1).any(-1)

    def iterator(self) -> Iterator[TensorDict]:
        while True:
            if self.observations is None:
                raise RuntimeError("call update_policy(policy, observations, iteration=...) first")
            pool = self.observations
            n = min(self.n_samp, pool.shape[0])
            if n < self.n_samp and not self.warned:
                self.warned = True
                logger.warning("ITER: the best tree's evaluation episodes visited %d states, fewer than "
                               "n_samp=%d, so it adds %d samples, not %d, for iteration %d (later ones "
                               "may too: the history's samples_added counts them; warned once). Raise "
                               "eval_episodes for more visited states, or lower n_samp",
                               n, self.n_samp, n, self.n_samp, self.iteration)
            idx = torch.randperm(pool.shape[0], generator=self.generator)[:n]
            obs = pool[idx]
            actions = label(self.oracle, obs, self.spec)
            self.oracle_queries += n
            if self.only_disagreements:
                keep = self._disagree(obs, actions)
                obs, actions = obs[keep], actions[keep]
            yield self._emit(as_samples(obs, actions, self.iteration))
