"""``EnvPoolPool``: ``N`` EnvPool envs, each running one episode, stepped only while unfinished.

The pool of :class:`~torchrl_trees.rollout.EnvPoolRunner` (private: use ``evaluate(...,
backend="envpool")``). EnvPool (``pip install "torchrl-trees[envpool]"``) steps its envs in C++
threads, several times faster than gymnasium for Box2D's LunarLander. Like
:class:`~torchrl_trees.envs._gym_pool.GymEnvPool` it has no seeding rule of its own: env ``i``
draws its episode from the seed ``seeds[i]`` it is given (EnvPool's ``env_seed``: a non-negative
``int32``).

EnvPool's ``step(actions, env_ids)`` steps only the given envs, also in its synchronous mode, so a
finished env is simply never sent again (EnvPool would auto-reset it and start an episode nobody
uses). Each env runs exactly one episode from its seed, so the same seed gives the same episode
for the same actions (common random numbers across ensemble members).

Differences from gymnasium (LunarLander-v3, checked in ``tests/envs/test_envpool.py``): the C++
physics and random draws differ from gymnasium's, so one seed gives different episodes on the two
(same distribution of returns and lengths, tested statistically); the observation is ``float32``
as gymnasium's, leg contacts included (0.0 or 1.0); the time limit (1000 steps) is EnvPool's own
``max_episode_steps`` and reported as truncation, as gymnasium's ``TimeLimit`` does.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from torchrl_trees.native.threads import available_cpus

__all__ = ["INSTALL_HINT", "EnvPoolPool", "envpool_has", "import_envpool"]

INSTALL_HINT = 'pip install "envpool>=1.2.5,<1.3"  (or pip install "torchrl-trees[envpool]")'


def import_envpool():
    """The ``envpool`` module; a clear ``ImportError`` naming the install command if it is missing."""
    try:
        import envpool
    except ImportError as err:
        raise ImportError(f"the envpool backend needs the envpool package: {INSTALL_HINT}") from err
    return envpool


def envpool_has(task_id: str) -> bool:
    """Whether EnvPool implements the gymnasium id ``task_id`` (imports envpool)."""
    return task_id in import_envpool().list_all_envs()


class EnvPoolPool:
    """``len(seeds)`` EnvPool envs of one gymnasium id; env ``i`` runs one episode from ``seeds[i]``.

    Args:
        task_id: a gymnasium id EnvPool implements (``"LunarLander-v3"``).
        seeds: one seed per env, ints in ``0 .. 2**31 - 1``.
        num_threads: EnvPool's worker threads; default: the cores this process may use.

    Shapes: ``reset() -> obs float32 [N, D]``; ``step(actions [N] (or [N, A]), active bool [N]) ->
    (obs [N, D], reward float64 [N], done bool [N])``, where inactive envs are not stepped (their
    observation stays, their reward is 0, done is False). An env must not be stepped after its
    episode ended (``done``): it raises a ``RuntimeError``.

    Example:
        >>> import numpy as np
        >>> from torchrl_trees.envs._envpool import EnvPoolPool
        >>> pool = EnvPoolPool("CartPole-v1", seeds=[0, 1, 0], num_threads=1)  # doctest: +SKIP
        >>> obs = pool.reset()                                                 # doctest: +SKIP
        >>> obs.shape, bool((obs[0] == obs[2]).all())                          # doctest: +SKIP
        ((3, 4), True)
        >>> obs, reward, done = pool.step(np.array([0, 1, 0]), np.array([True, False, True]))  # doctest: +SKIP
        >>> reward.tolist()                                                    # doctest: +SKIP
        [1.0, 0.0, 1.0]
    """

    def __init__(self, task_id: str, seeds: Sequence[int], *, num_threads: int | None = None):
        envpool = import_envpool()
        self.n = len(seeds)
        if self.n < 1:
            raise ValueError("EnvPoolPool needs at least one seed (one env per seed)")
        seeds = [int(s) for s in seeds]
        if min(seeds) < 0 or max(seeds) > 2**31 - 1:
            raise ValueError("EnvPool seeds must be ints in 0 .. 2**31 - 1 (EnvPool's env_seed is int32)")
        if num_threads is None:
            num_threads = available_cpus()
        if not isinstance(num_threads, int) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive int, got {num_threads!r}")
        if task_id not in envpool.list_all_envs():
            raise ValueError(
                f"EnvPool has no {task_id!r}; use backend='gym' (or 'auto') for this env"
            )
        self.env = envpool.make(
            task_id, env_type="gymnasium", num_envs=self.n, batch_size=self.n, seed=0,
            env_seed=seeds, num_threads=min(num_threads, self.n),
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
        active = np.asarray(active, dtype=bool)
        if active.shape != (self.n,):
            raise ValueError(f"active must be a bool mask of shape ({self.n},), got {active.shape}")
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
