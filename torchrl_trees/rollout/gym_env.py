"""``GymRunner`` (``backend="gym"``): ``T × E`` gymnasium envs, registry ids and user factories alike."""

from __future__ import annotations

import os

from torchrl_trees.envs._gym_pool import GymEnvPool
from torchrl_trees.rollout.loop import NumpyPool, SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds


class GymRunner(SteppedRunner):
    """``n = T × E`` ``gym.make`` envs (time limit included) in a :class:`~torchrl_trees.envs._gym_pool.GymEnvPool`:
    gymnasium's own physics and reward, the yardstick for oracles. A registry env is built from its
    gymnasium id (importing :mod:`torchrl_trees.envs` registered CartPole-SwingUp), a user's by its
    ``make_one``; ``vectorization="async"``: in ``num_workers`` processes (default one per core).

    Example:
        >>> import gymnasium as gym
        >>> from torchrl_trees import load_oracle
        >>> from torchrl_trees.envs import resolve_env
        >>> env = resolve_env(lambda: gym.make("CartPole-v1"))  # a user's factory
        >>> GymRunner().run(load_oracle("cartpole"), env, episodes=2, seed=0).lengths
        tensor([[500, 500]])
    """

    name = "gym"

    def supports_env(self, env):
        return None if env.kind in ("registry", "gym") else f"{env.spec.name} is not a gymnasium env"

    def start(self, env, n, episodes, seed, *, num_workers, vectorization, **_):
        workers = 0 if vectorization == "sync" else num_workers or min(os.cpu_count() or 1, n)
        source = env.spec.gym_id if env.kind == "registry" else env.make_one
        pool = GymEnvPool(source, episode_seeds(seed, episodes).tolist() * (n // episodes), num_workers=workers)
        return NumpyPool(pool, env.spec, n, as_list=env.spec.discrete)  # Python ints: cheapest Discrete.contains
