"""``EnvPoolRunner`` (``backend="envpool"``, opt-in). EnvPool's ``step(actions, env_ids)`` steps only
the given envs, also in its synchronous mode, so a finished env is simply never sent again (EnvPool
would auto-reset it and start an episode nobody uses). Differences from gymnasium (LunarLander-v3,
checked in ``tests/envs/test_envpool.py``): the C++ physics and random draws differ, so one seed
gives different episodes on the two (same distribution of returns and lengths, tested
statistically); the observation is ``float32`` as gymnasium's, leg contacts included (0.0 or 1.0);
the time limit (1000 steps) is EnvPool's own ``max_episode_steps`` and reported as truncation, as
gymnasium's ``TimeLimit`` does.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from torchrl_trees.native.threads import available_cpus
from torchrl_trees.rollout.loop import NumpyPool, SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds


def import_envpool():
    """The ``envpool`` module; a clear ``ImportError`` naming the install command if it is missing."""
    try:
        import envpool
    except ImportError as err:
        raise ImportError('the envpool backend needs the envpool package: pip install "envpool>=1.2.5,<1.3"  '
                          '(or pip install "torchrl-trees[envpool]")') from err
    return envpool


class EnvPoolRunner(SteppedRunner):
    """``n = T × E`` envs of a registry env's gymnasium id in an :class:`EnvPoolPool`, several times
    faster than gymnasium for LunarLander's Box2D. Without EnvPool installed :meth:`supports_env`
    raises the ``ImportError`` that names the install command.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> EnvPoolRunner().supports_env(resolve_env("cartpole_swingup"))  # doctest: +SKIP
        "EnvPool has no 'CartPoleSwingUp-v1' (cartpole_swingup); use backend='auto' or 'gym' for this env"
    """

    name = "envpool"

    def supports_env(self, env):
        envpool = import_envpool()
        if env.kind != "registry" or env.spec.gym_id not in envpool.list_all_envs():
            return f"EnvPool has no {env.spec.gym_id!r} ({env.spec.name}); use backend='auto' or 'gym' for this env"
        return None

    def start(self, env, n, episodes, seed, *, num_workers, **_):
        seeds = (episode_seeds(seed, episodes) >> 1).tolist() * (n // episodes)  # int32 seeds
        return NumpyPool(EnvPoolPool(env.spec.gym_id, seeds, num_threads=num_workers), env.spec, n)


class EnvPoolPool:
    """``len(seeds)`` EnvPool envs of one gymnasium id EnvPool implements (``"LunarLander-v3"``); env
    ``i`` runs one episode from its ``env_seed`` ``seeds[i]`` (ints in ``0 .. 2**31 - 1``), on
    ``num_threads`` threads (default: the cores this process may use). ``reset`` and ``step`` as
    :class:`~torchrl_trees.envs._gym_pool.GymEnvPool`'s (actions ``[N]`` or ``[N, A]``); stepping an
    env after its episode ended raises a ``RuntimeError``.
    """

    def __init__(self, task_id: str, seeds: Sequence[int], *, num_threads: int | None = None):
        self.n = len(seeds)
        if num_threads is None:
            num_threads = available_cpus()
        if not isinstance(num_threads, int) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive int, got {num_threads!r}")
        self.env = import_envpool().make(
            task_id, env_type="gymnasium", num_envs=self.n, batch_size=self.n, seed=0,
            env_seed=[int(s) for s in seeds], num_threads=min(num_threads, self.n),
        )
        self.discrete = hasattr(self.env.action_space, "n")
        self._obs: np.ndarray | None = None
        self._done = np.zeros(self.n, dtype=bool)

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset()
        self._obs = np.asarray(obs, dtype=np.float32).copy()
        self._done[:] = False
        return self._obs.copy()

    def step(self, actions, active: np.ndarray):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        if (active & self._done).any():
            raise RuntimeError("an env was stepped after its episode ended (EnvPool would auto-reset it)")
        reward = np.zeros(self.n, dtype=np.float64)
        done = np.zeros(self.n, dtype=bool)
        ids = np.flatnonzero(active).astype(np.int32)
        if len(ids):
            actions = np.asarray(actions)[ids]
            actions = actions.astype(np.int32) if self.discrete else actions.astype(np.float32)
            obs, r, term, trunc, info = self.env.step(actions, ids)
            at = np.asarray(info["env_id"])  # results come back per env id
            self._obs[at] = obs
            reward[at] = r
            done[at] = np.logical_or(term, trunc)
            self._done |= done
        return self._obs.copy(), reward, done

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()
