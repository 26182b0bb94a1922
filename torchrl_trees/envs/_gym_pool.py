"""``GymEnvPool``: the pool of :class:`~torchrl_trees.rollout.GymRunner`, many gymnasium envs, each
running one episode from the seed it is given, stepped only while unfinished.

A gymnasium vector env steps every sub-env on every call: with autoreset disabled it refuses to step
a finished one, with autoreset it starts new episodes nobody asked for. :class:`GymEnvPool` holds
plain ``gym.make`` envs (time limit included) and steps only those marked active. With
``num_workers > 0`` the envs are split into contiguous chunks, one spawned worker process per chunk
(scripts need a ``__main__`` guard), which pays off where the physics dominates (LunarLander's
Box2D). It lives in this light package, not in :mod:`torchrl_trees.rollout`, so workers start quickly.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["GymEnvPool"]


class _Chunk:
    """``len(seeds)`` gymnasium envs of one id (or of one constructor), in this process."""

    def __init__(self, gym_id: str | Callable, seeds: Sequence[int]):
        import gymnasium as gym

        if callable(gym_id):
            self.envs = [gym_id() for _ in seeds]
        else:
            if gym_id not in gym.registry:
                import torchrl_trees.envs  # noqa: F401  (registers CartPoleSwingUp-v1)
            self.envs = [gym.make(gym_id, disable_env_checker=True) for _ in seeds]
        self.seeds = [int(s) for s in seeds]
        self.obs: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        # a user's env that returns observations of another shape than its space is refused by the
        # wrapper resolve_env puts around it (envs.factory._checked), before they reach this array
        obs = [env.reset(seed=s)[0] for env, s in zip(self.envs, self.seeds, strict=True)]
        self.obs = np.stack(obs).astype(np.float32)
        return self.obs.copy()

    def step(self, actions, active: np.ndarray):
        if self.obs is None:
            raise RuntimeError("call reset() before step()")
        obs = self.obs
        reward = np.zeros(len(self.envs), dtype=np.float64)
        done = np.zeros(len(self.envs), dtype=bool)
        for i in np.flatnonzero(active).tolist():
            obs[i], reward[i], term, trunc, _ = self.envs[i].step(actions[i])
            done[i] = term or trunc
        return obs.copy(), reward, done

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _worker(conn, gym_id: str | Callable, seeds: Sequence[int]) -> None:
    chunk = _Chunk(gym_id, seeds)
    try:
        while True:
            cmd, data = conn.recv()
            if cmd == "reset":
                conn.send(chunk.reset())
            elif cmd == "step":
                conn.send(chunk.step(*data))
            else:
                break
    finally:
        chunk.close()
        conn.close()


class GymEnvPool:
    """``len(seeds)`` gymnasium envs ``gym_id``; env ``i`` is reset with ``seeds[i]``.

    Args:
        gym_id: gymnasium id (``"LunarLander-v3"``), or a zero-argument constructor of one env
            (time limit included; it must pickle for ``num_workers > 0``).
        seeds: one reset seed per env.
        num_workers: 0 (default) steps the envs in this process; ``k > 0`` in ``k`` worker processes.

    Shapes: ``reset() -> obs float32 [N, D]``; ``step(actions [N], active bool [N]) -> (obs [N, D],
    reward float64 [N], done bool [N])``, where inactive envs are not stepped (their observation
    stays, their reward is 0, done is False). Actions are numpy arrays or lists (Python ints for
    discrete spaces are the fastest to check).
    """

    def __init__(self, gym_id: str | Callable, seeds: Sequence[int], *, num_workers: int = 0):
        self.n = len(seeds)
        if not isinstance(num_workers, int) or num_workers < 0:
            raise ValueError(f"num_workers must be an int >= 0, got {num_workers!r}")
        self.num_workers = min(num_workers, self.n)
        self._obs: np.ndarray | None = None
        self._chunk, self._conns, self._procs = None, [], []
        if self.num_workers == 0:
            self._chunk = _Chunk(gym_id, seeds)
            return
        edges = np.linspace(0, self.n, self.num_workers + 1).round().astype(int).tolist()
        self._bounds = list(itertools.pairwise(edges))
        ctx = mp.get_context("spawn")
        for lo, hi in self._bounds:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, gym_id, list(seeds[lo:hi])), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    def reset(self) -> np.ndarray:
        if self._chunk is not None:
            return self._chunk.reset()
        for conn in self._conns:
            conn.send(("reset", None))
        self._obs = np.concatenate([conn.recv() for conn in self._conns])
        return self._obs.copy()

    def step(self, actions, active: np.ndarray):
        if self._chunk is not None:
            return self._chunk.step(actions, active)
        busy = []
        for k, ((lo, hi), conn) in enumerate(zip(self._bounds, self._conns, strict=True)):
            if active[lo:hi].any():
                conn.send(("step", (actions[lo:hi], active[lo:hi])))
                busy.append(k)
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, done = self._obs, np.zeros(self.n), np.zeros(self.n, dtype=bool)
        for k in busy:
            lo, hi = self._bounds[k]
            obs[lo:hi], reward[lo:hi], done[lo:hi] = self._conns[k].recv()
        return obs.copy(), reward, done

    def close(self) -> None:
        if self._chunk is not None:
            self._chunk.close()
            return
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
