"""The ``Runner`` contract (one way of running ``T × E`` episodes) and the one episode-seed rule."""

from __future__ import annotations

import numpy as np

from torchrl_trees.rollout.result import EvaluationResult

__all__ = ["Runner", "episode_seeds"]


def episode_seeds(seed: int, episodes: int) -> np.ndarray:
    """The reset seeds ``s`` of an evaluation, ``uint32 [E]``: ``SeedSequence(seed).generate_state(E)``.

    ``s[e]`` depends on ``seed`` and ``e`` only. Every runner that seeds its envs one by one uses
    them: gymnasium's ``reset(seed=s[e])``, a TorchRL env's ``set_seed(s[e])``, EnvPool's
    ``env_seed = s[e] >> 1`` (its seeds are ``int32``).

    >>> episode_seeds(0, 3).tolist() == episode_seeds(0, 4)[:3].tolist()
    True
    """
    return np.random.SeedSequence(seed).generate_state(episodes)


class Runner:
    """One way of running ``T × E`` envs, each one episode, with one policy (``T`` ensemble members).

    As the backends of TorchRL's ``Evaluator`` (``torchrl/collectors/_evaluator.py``), a runner only
    runs episodes: :func:`~torchrl_trees.rollout.select_runner` picks it,
    :func:`~torchrl_trees.rollout.evaluate` checks the arguments. Subclasses set :attr:`name` and
    implement :meth:`supports_env` and :meth:`run` (or, stepping an env object,
    :meth:`~torchrl_trees.rollout.SteppedRunner.start`).

    Attributes:
        name: the ``backend=`` value that names it.
        twin: the backend that runs this runner's episodes for the policies it cannot run, or ``None``.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> from torchrl_trees.rollout import RUNNERS
        >>> RUNNERS["fused"].twin, RUNNERS["gym"].supports_env(resolve_env("lunarlander"))
        ('torch', None)
    """

    name: str = ""
    twin: str | None = None

    def supports_env(self, env) -> str | None:
        """Why it cannot run the :class:`~torchrl_trees.envs.ResolvedEnv` ``env``, with the fix; ``None``: it can."""
        raise NotImplementedError

    def supports(self, policy, env, device="cpu") -> str | None:
        """Why it cannot run ``policy`` on ``env`` and ``device``, with the fix; ``None``: it can."""
        return self.supports_env(env)

    def unavailable(self, warn: bool = False) -> str | None:
        """Why it cannot run on this machine (``None``: it can); ``warn``: say so, once per process."""
        return None

    def run(self, policy, env, *, episodes: int, seed: int, record: bool = True, device="cpu",
            num_workers: int | None = None, vectorization: str = "sync",
            progress: bool = False) -> EvaluationResult:
        """``episodes`` episodes per member from ``seed`` (``record``: keep the visited observations)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
