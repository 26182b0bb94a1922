"""The ``Runner`` contract (one way of running ``T × E`` episodes), its ``EvaluationResult`` and the
one episode-seed rule."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class EvaluationResult:
    """What :func:`~torchrl_trees.rollout.evaluate` measured, for ``T`` ensemble members × ``E`` episodes.

    Attributes:
        returns: undiscounted episode returns, ``float64 [T, E]``.
        lengths: episode lengths (steps), ``int64 [T, E]``.
        observations: the observations at which the policy acted, ``float32 [N, D]``
            (``N = lengths.sum()``), flat and ordered by member, then episode, then step; the reset
            observation is included, the observation after the last step is not. ``None`` when
            ``record_observations=False``.
        member: ensemble member of each observation, ``int64 [N]`` (or ``None``).
        episode: episode index ``e`` (in ``0..E-1``) of each observation, ``int64 [N]`` (or ``None``).

    Example:
        >>> from torchrl_trees import ObliqueTree, TreePolicy, evaluate, make_env
        >>> push = lambda t: ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, t]]), torch.zeros(1), torch.eye(2))
        >>> trees = ObliqueTree.stack([push(0.0), push(0.5), push(1.0)])     # an ensemble of 3 trees
        >>> result = evaluate(TreePolicy(trees, make_env("cartpole")), "cartpole", episodes=10, seed=0)
        >>> result.returns.shape, result.mean_return.shape
        (torch.Size([3, 10]), torch.Size([3]))
        >>> result.member_observations(2).shape[0] == int(result.lengths[2].sum())
        True
    """

    returns: torch.Tensor
    lengths: torch.Tensor
    observations: torch.Tensor | None = None
    member: torch.Tensor | None = None
    episode: torch.Tensor | None = None

    @classmethod
    def from_flat(cls, returns: torch.Tensor, lengths: torch.Tensor, observations: torch.Tensor | None,
                  episodes: int) -> EvaluationResult:
        """From ``returns``, ``lengths [T·E]`` (env ``t·E + e``) and observations ``[lengths.sum(), D]``
        ordered by env, then step (or ``None``)."""
        shape = (returns.shape[0] // episodes, episodes)
        result = cls(returns=returns.reshape(shape), lengths=lengths.reshape(shape))
        if observations is not None:
            env_id = torch.arange(returns.shape[0]).repeat_interleave(lengths.reshape(-1))
            result.observations, result.member, result.episode = observations, env_id // episodes, env_id % episodes
        return result

    @property
    def ensemble_size(self) -> int:
        """``T``, the number of ensemble members (1 for a plain actor)."""
        return self.returns.shape[0]

    @property
    def episodes(self) -> int:
        """``E``, the number of episodes per member."""
        return self.returns.shape[1]

    @property
    def mean_return(self) -> torch.Tensor:
        """Mean return per member, ``float64 [T]``."""
        return self.returns.mean(-1)

    @property
    def std_return(self) -> torch.Tensor:
        """Standard deviation of the return per member, ``float64 [T]``."""
        return self.returns.std(-1)

    def distance(self, spec) -> torch.Tensor | None:
        """How far each episode travelled forward, ``float64 [T, E]``, for a locomotion task (an
        :class:`~torchrl_trees.envs.EnvSpec` with ``forward_velocity``): ``dt`` times the sum of the
        observed forward velocity over the episode's steps. ``None`` for other tasks or when no
        observations were recorded. A return without distance can be a reward exploit: a Hopper that
        stands still collects its alive bonus for 1,000 steps.
        """
        if spec.forward_velocity is None or self.observations is None:
            return None
        index, dt = spec.forward_velocity
        flat = self.member * self.episodes + self.episode
        total = torch.zeros(self.returns.numel(), dtype=torch.float64)
        total.index_add_(0, flat, self.observations[:, index].double())
        return (dt * total).reshape(self.returns.shape)

    def member_observations(self, t: int) -> torch.Tensor:
        """The observations member ``t`` visited, ``[N_t, D]`` (``N_t = lengths[t].sum()``)."""
        if self.observations is None:
            raise ValueError("no observations were recorded; evaluate(..., record_observations=True)")
        if not -self.ensemble_size <= t < self.ensemble_size:
            raise IndexError(f"member {t} out of range for an ensemble of {self.ensemble_size}")
        t = t % self.ensemble_size
        offsets = torch.cat((self.lengths.new_zeros(1), self.lengths.sum(-1).cumsum(0)))
        return self.observations[offsets[t] : offsets[t + 1]]


def episode_seeds(seed: int, episodes: int) -> np.ndarray:
    """The reset seeds ``s`` of an evaluation, ``uint32 [E]``: ``SeedSequence(seed).generate_state(E)``.

    ``s[e]`` depends on ``seed`` and ``e`` only: gymnasium's ``reset(seed=s[e])``, a TorchRL env's
    ``set_seed(s[e])``, EnvPool's ``env_seed = s[e] >> 1`` (its seeds are ``int32``).

    >>> episode_seeds(0, 3).tolist() == episode_seeds(0, 4)[:3].tolist()
    True
    """
    return np.random.SeedSequence(seed).generate_state(episodes)


class Runner:
    """One way of running ``T × E`` envs with one policy (``T`` ensemble members), each env one episode.

    Env ``t·E + e`` runs member ``t`` from the ``e``-th initial state until its episode ends (a
    finished env stops, the run ends with the last one: no bias towards short episodes); runners
    that seed envs one by one seed env ``t·E + e`` from :func:`episode_seeds` ``[e]``. As the
    backends of TorchRL's ``Evaluator``, a runner only runs episodes: :func:`~torchrl_trees.rollout.select_runner`
    picks it, :func:`~torchrl_trees.rollout.evaluate` checks the arguments. Subclasses set :attr:`name`
    and implement :meth:`supports_env` and :meth:`run` (or :meth:`~torchrl_trees.rollout.SteppedRunner.start`).

    Attributes:
        name: the ``backend=`` value that names it.
        twin: the backend that runs this runner's episodes for the policies it cannot run, or ``None``.
        custom_envs: whether ``backend=name`` may be asked for an env outside the registry (its
            :meth:`supports_env` then decides); otherwise only ``"auto"`` runs those.

    Example:
        >>> from torchrl_trees.envs import resolve_env
        >>> from torchrl_trees.rollout import RUNNERS
        >>> RUNNERS["fused"].twin, RUNNERS["gym"].supports_env(resolve_env("lunarlander"))
        ('torch', None)
    """

    name: str = ""
    twin: str | None = None
    custom_envs: bool = False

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
