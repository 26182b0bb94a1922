"""Episode returns of an oracle on the *gymnasium* environments, with the true env reward.

This is the yardstick of the shipped oracles: every episode ``i`` is an independent gymnasium env
reset with seed ``seed + i`` and stepped until it terminates or is truncated by its ``TimeLimit``;
all live episodes are acted on in one batched call of the actor.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

import torchrl_trees.envs  # noqa: F401  (registers CartPoleSwingUp-v1)
from torchrl_trees.envs.registry import get_spec

__all__ = ["episode_returns"]


@torch.no_grad()
def episode_returns(actor, env: str, episodes: int = 100, seed: int = 0) -> torch.Tensor:
    """Run ``episodes`` full episodes of ``env`` with ``actor``; return their returns ``[episodes]``.

    Args:
        actor: a module reading ``"observation"`` ``[B, D]`` and writing ``"action"`` in the env's
            encoding (int64 index ``[B]`` for discrete envs, float ``[B, A]`` for continuous ones),
            e.g. :func:`torchrl_trees.oracles.load_oracle`'s result.
        env: short environment name.
        episodes: number of episodes (one env each).
        seed: episode ``i`` is reset with seed ``seed + i``; pick seeds training never used.

    Returns:
        float64 tensor of undiscounted true-reward returns, shape ``[episodes]``.

    Example:
        >>> from torch import nn
        >>> from torchrl_trees.oracles import oracle_actor
        >>> actor = oracle_actor(nn.Linear(4, 2), "cartpole")
        >>> episode_returns(actor, "cartpole", episodes=3, seed=123).shape
        torch.Size([3])
    """
    spec = get_spec(env)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    envs = [gym.make(spec.gym_id) for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]).astype(np.float32)
    returns = np.zeros(episodes, dtype=np.float64)
    alive = np.ones(episodes, dtype=bool)
    obs_t = torch.as_tensor(obs)
    while alive.any():
        idx = np.flatnonzero(alive)
        td = TensorDict(observation=obs_t[idx], batch_size=[len(idx)])
        action = actor(td)["action"].cpu().numpy()
        for j, i in enumerate(idx):
            a = int(action[j]) if spec.discrete else action[j].astype(np.float32)
            o, r, term, trunc, _ = envs[i].step(a)
            returns[i] += float(r)
            obs_t[i] = torch.as_tensor(o, dtype=torch.float32)
            if term or trunc:
                alive[i] = False
    for e in envs:
        e.close()
    return torch.as_tensor(returns)
