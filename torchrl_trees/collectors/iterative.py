"""ITER's collector: the best tree so far generates observations, the oracle labels them (Algorithm 1)."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import ReplayBuffer

from torchrl_trees.collectors.base import SamplerBase, as_samples, label
from torchrl_trees.envs import EnvSpec, resolve_env
from torchrl_trees.envs.actions import check_action

__all__ = ["IterativeSampler"]


class IterativeSampler(SamplerBase):
    """A collector whose policy is swapped every ITER iteration for the best tree so far.

    It never rolls out by itself: the observations are those the best tree visited during its
    evaluation episodes, which the distillation loop hands over with :meth:`update_policy` (reusing them
    costs no extra environment steps). Each batch drawn is ``n_samp`` of them chosen uniformly at random
    without replacement (lines 10-11 of Algorithm 1), relabelled by the oracle.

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
        super().__init__(oracle, replay_buffer=replay_buffer)
        self.spec = None if env is None else env if isinstance(env, EnvSpec) else resolve_env(env).spec
        if n_samp < 1:
            raise ValueError(f"n_samp must be >= 1, got {n_samp}")
        self.n_samp = int(n_samp)
        self.only_disagreements = bool(only_disagreements)
        self.action_atol = float(action_atol)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.seed = int(seed)
        self.policy: TensorDictModuleBase | None = None
        self.observations: torch.Tensor | None = None
        self.iteration = 0

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        self.generator.manual_seed(int(seed))
        return super().set_seed(seed)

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
            idx = torch.randperm(pool.shape[0], generator=self.generator)[:n]
            obs = pool[idx]
            actions = label(self.oracle, obs, self.spec)
            self.oracle_queries += n
            if self.only_disagreements:
                keep = self._disagree(obs, actions)
                obs, actions = obs[keep], actions[keep]
            yield self._emit(as_samples(obs, actions, self.iteration))
