"""``EnvPoolRunner`` (``backend="envpool"``, opt-in): ``T × E`` EnvPool envs in its C++ threads."""

from __future__ import annotations

from torchrl_trees.envs._envpool import EnvPoolPool, envpool_has, import_envpool
from torchrl_trees.rollout.loop import NumpyPool, SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds

__all__ = ["EnvPoolRunner"]


class EnvPoolRunner(SteppedRunner):
    """``n = T × E`` envs of a registry env's gymnasium id in an :class:`~torchrl_trees.envs._envpool.EnvPoolPool`,
    several times faster than gymnasium for LunarLander's Box2D; only the unfinished ones step.

    Env ``t·E + e`` is EnvPool's env with ``env_seed = episode_seeds(seed, E)[e] >> 1`` (halved to
    fit EnvPool's ``int32``); ``num_workers`` are EnvPool's threads. Needs ``pip install
    "torchrl-trees[envpool]"``: without it :meth:`supports_env` raises the ``ImportError`` that says so.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> EnvPoolRunner().supports_env(resolve_env("cartpole_swingup"))  # doctest: +SKIP
        "EnvPool has no 'CartPoleSwingUp-v1' (cartpole_swingup); use backend='auto' or 'gym' for this env"
    """

    name = "envpool"

    def supports_env(self, env):
        import_envpool()  # a clear ImportError with the install command
        if env.kind != "registry" or not envpool_has(env.spec.gym_id):
            return f"EnvPool has no {env.spec.gym_id!r} ({env.spec.name}); use backend='auto' or 'gym' for this env"
        return None

    def start(self, env, n, episodes, seed, *, num_workers, **_):
        seeds = (episode_seeds(seed, episodes) >> 1).tolist() * (n // episodes)  # int32 seeds
        return NumpyPool(EnvPoolPool(env.spec.gym_id, seeds, num_threads=num_workers), env.spec, n)
