"""EPS: samples from the oracle's own episodes (the paper's §3.4.1)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer
from torchrl.envs.utils import ExplorationType

from torchrl_trees.collectors.base import SamplerBase, as_samples
from torchrl_trees.collectors.options import SamplerOptions, check_int, check_positive
from torchrl_trees.envs import resolve_env
from torchrl_trees.envs.actions import check_action
from torchrl_trees.oracles.actor import follow_action_spec

__all__ = ["EpisodeSampler", "EpsOptions"]


@dataclass(frozen=True)
class EpsOptions(SamplerOptions):
    """EPS: ``n_samples`` (``n_s``) observations of the oracle's own episodes; one iteration.

    >>> EpsOptions(n_samples=0)
    Traceback (most recent call last):
    ...
    ValueError: n_samples must be an integer >= 1, got 0
    """

    name: ClassVar[str] = "eps"
    n_samples: int = 30_000

    def __post_init__(self):
        check_positive(n_samples=self.n_samples)

    def initial_data(self, oracle, env, *, seed, replay_buffer) -> EpisodeSampler:
        return EpisodeSampler(oracle, env, n_samples=self.n_samples, seed=seed, replay_buffer=replay_buffer)


class EpisodeSampler(SamplerBase):
    """EPS: the oracle acts deterministically for whole episodes until ``n_samples`` are logged.

    Runs ``num_envs`` copies of the environment side by side under a TorchRL
    :class:`~torchrl.collectors.Collector`; every visited observation is logged with the oracle's
    action (which is, by construction, its label). Episodes that are still running when the budget is
    reached are cut there, as in the paper.

    Args:
        oracle: deterministic actor, ``"observation"`` -> ``"action"``.
        env_name: a registry name (see :data:`torchrl_trees.envs.ENVS`) or any env
            :func:`~torchrl_trees.envs.resolve_env` accepts (gymnasium id or ``Env``, TorchRL env,
            constructor). The oracle's actions are checked and written in the env's encoding
            (:func:`~torchrl_trees.oracles.actor.follow_action_spec`); the samples' ``"action"`` is
            the index (discrete) or the float action, whatever that encoding.
        n_samples: number of samples to log (``n_s``; ITER's ``n_b``).
        num_envs: environments stepped together (default: enough for the budget to be spent in one
            step-limit's worth of steps, at most 256).
        seed: seed of the environments (initial states).
        iteration: value of the ``"iteration"`` entry of the samples.
        replay_buffer: optional buffer the samples are written to.

    Yields:
        TensorDicts of batch ``[n]`` with ``"observation"`` ``[n, D]``, ``"action"``, ``"iteration"``,
        ``"episode"`` (an id per episode) and ``"step"`` (the time step within the episode); at most
        ``n_samples`` frames in total, in time order.

    Example:
        >>> from torchrl_trees.oracles import load_oracle
        >>> data = EpisodeSampler(load_oracle("pendulum"), "pendulum", n_samples=1000).collect()
        >>> data["observation"].shape
        torch.Size([1000, 3])
    """

    def __init__(
        self,
        oracle: TensorDictModuleBase,
        env_name: str,
        *,
        n_samples: int,
        num_envs: int | None = None,
        seed: int = 0,
        iteration: int = 0,
        replay_buffer: ReplayBuffer | None = None,
    ):
        self.env = resolve_env(env_name)
        self.spec = self.env.spec
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        if num_envs is None:
            num_envs = min(256, math.ceil(n_samples / self.spec.max_episode_steps))
        self.num_envs = min(check_int("num_envs", num_envs, minimum=1), n_samples)
        steps = min(self.spec.max_episode_steps, math.ceil(self.n_samples / self.num_envs))
        super().__init__(oracle, seed=seed, total_frames=self.n_samples, frames_per_batch=steps * self.num_envs,
                         replay_buffer=replay_buffer)
        self.iteration = int(iteration)

    def iterator(self) -> Iterator[TensorDict]:
        env = self.env.make(batch_size=self.num_envs, seed=self.seed)
        frames_per_batch = self.frames_per_batch  # the frames of num_envs episodes (or of the budget)
        collector = Collector(
            env,
            follow_action_spec(self.oracle, self.spec, env.action_spec[0]),
            frames_per_batch=frames_per_batch,
            total_frames=math.ceil(self.n_samples / frames_per_batch) * frames_per_batch,
            exploration_type=ExplorationType.DETERMINISTIC,
            auto_register_policy_transforms=False,
        )
        remaining = self.n_samples
        step_in_episode = torch.zeros(self.num_envs, dtype=torch.long)
        try:
            for batch in collector:  # [num_envs, steps]
                batch = batch.transpose(0, 1)  # [steps, num_envs]: time order across envs
                done = batch["next", "done"].squeeze(-1)
                # the time step of every frame within its episode
                step = torch.empty(done.shape, dtype=torch.long)
                for t in range(batch.shape[0]):
                    step[t] = step_in_episode
                    step_in_episode = torch.where(done[t], 0, step_in_episode + 1)
                flat = batch.reshape(-1)[:remaining]
                finite = torch.isfinite(flat["observation"]).all(-1)
                if not bool(finite.all()):
                    raise ValueError(
                        f"env {self.spec.name!r} returned non-finite observations in {int((~finite).sum())} "
                        f"of {finite.numel()} oracle steps (first: {flat['observation'][~finite][0].tolist()}); "
                        "trees and oracles cannot act on NaN or inf. Fix the env, or wrap it with a "
                        "transform that imputes those values")
                samples = as_samples(flat["observation"].to(torch.float32),
                                     check_action(self.spec, flat["action"], flat.batch_size), self.iteration)
                samples.update({"episode": flat["collector", "traj_ids"], "step": step.reshape(-1)[:remaining]})
                remaining -= samples.numel()
                self.oracle_queries += batch.numel()  # the oracle acted on every collected frame
                self.env_steps += batch.numel()
                yield self._emit(samples)
                if remaining <= 0:
                    break
        finally:
            collector.shutdown()
