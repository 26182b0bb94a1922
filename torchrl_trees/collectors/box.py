"""BB: oracle labels at uniform random points of the box its episodes visited (the paper's §3.4.2)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.data import ReplayBuffer

from torchrl_trees.collectors.base import SamplerBase, as_samples, label
from torchrl_trees.collectors.episodes import EpisodeSampler
from torchrl_trees.collectors.options import SamplerOptions, check_int, check_number, check_positive
from torchrl_trees.envs import EnvSpec, resolve_env

__all__ = ["BBOptions", "BoundingBox", "BoundingBoxSampler"]


@dataclass(frozen=True)
class BBOptions(SamplerOptions):
    """BB: ``n_samples`` uniform points in the oracle's visited box widened by ``iqr_factor`` IQRs.

    >>> BBOptions(iqr_factor=float("nan"))
    Traceback (most recent call last):
    ...
    ValueError: iqr_factor must be a finite number, got nan
    """

    name: ClassVar[str] = "bb"
    n_samples: int = 30_000
    iqr_factor: float = 1.5

    def __post_init__(self):
        check_positive(n_samples=self.n_samples)
        check_number("iqr_factor", self.iqr_factor, minimum=0)

    def initial_data(self, oracle, env, *, seed, replay_buffer) -> BoundingBoxSampler:
        return BoundingBoxSampler(oracle, env, n_samples=self.n_samples, iqr_factor=self.iqr_factor, seed=seed,
                                  replay_buffer=replay_buffer)


@dataclass(frozen=True)
class BoundingBox:
    """Per-dimension sampling bounds, and angle bounds for each ``(cos, sin)`` pair.

    ``low``/``high`` are ``[D]``; for the dimensions of an angle pair they are unused and the angle
    ``theta = atan2(sin, cos)`` is drawn from ``[angle_low[k], angle_high[k]]`` instead.
    """

    low: torch.Tensor
    high: torch.Tensor
    angle_pairs: tuple[tuple[int, int], ...]
    angle_low: torch.Tensor
    angle_high: torch.Tensor

    @classmethod
    def from_observations(
        cls,
        observations: torch.Tensor,
        env_name,
        iqr_factor: float = 1.5,
    ) -> BoundingBox:
        """``[min - f·IQR, max + f·IQR]`` of the visited observations, clipped to the env's bounds.

        ``env_name``: anything :func:`~torchrl_trees.envs.resolve_env` accepts, or an
        :class:`~torchrl_trees.envs.EnvSpec`. Unbounded dimensions (``±inf``) keep the visited box.
        """
        spec = env_name if isinstance(env_name, EnvSpec) else resolve_env(env_name).spec
        obs = observations.double()

        def widened(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            q25, q75 = torch.quantile(x, torch.tensor([0.25, 0.75], dtype=x.dtype), dim=0)
            iqr = q75 - q25
            return x.min(0).values - iqr_factor * iqr, x.max(0).values + iqr_factor * iqr

        low, high = widened(obs)
        low = torch.maximum(low, torch.tensor(spec.observation_low, dtype=obs.dtype))
        high = torch.minimum(high, torch.tensor(spec.observation_high, dtype=obs.dtype))
        pairs = spec.angle_pairs
        if pairs:
            theta = torch.stack([torch.atan2(obs[:, s], obs[:, c]) for c, s in pairs], -1)
            a_low, a_high = widened(theta)
            a_low, a_high = a_low.clamp(min=-math.pi), a_high.clamp(max=math.pi)
        else:
            a_low = a_high = torch.empty(0, dtype=obs.dtype)
        return cls(low.float(), high.float(), pairs, a_low.float(), a_high.float())

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` uniform points ``[n, D]``; angle pairs are ``(cos θ, sin θ)`` of a uniform ``θ``."""
        u = torch.rand(n, self.low.numel(), generator=generator)
        x = self.low + u * (self.high - self.low)
        if self.angle_pairs:
            v = torch.rand(n, len(self.angle_pairs), generator=generator)
            theta = self.angle_low + v * (self.angle_high - self.angle_low)
            for k, (c, s) in enumerate(self.angle_pairs):
                x[:, c], x[:, s] = torch.cos(theta[:, k]), torch.sin(theta[:, k])
        return x

    def contains(self, x: torch.Tensor, atol: float = 1e-6) -> torch.Tensor:
        """Whether each row of ``x`` ``[n, D]`` lies in the box (angle pairs: on the arc)."""
        free = torch.ones(x.shape[-1], dtype=torch.bool)
        inside = torch.ones(x.shape[0], dtype=torch.bool)
        for k, (c, s) in enumerate(self.angle_pairs):
            free[c] = free[s] = False
            theta = torch.atan2(x[:, s], x[:, c])
            on_circle = (x[:, c] ** 2 + x[:, s] ** 2 - 1).abs() <= 10 * atol
            inside &= on_circle & (theta >= self.angle_low[k] - atol) & (theta <= self.angle_high[k] + atol)
        lo, hi = self.low[free] - atol, self.high[free] + atol
        return inside & ((x[:, free] >= lo) & (x[:, free] <= hi)).all(-1)


class BoundingBoxSampler(SamplerBase):
    """BB: ``n_samples`` uniform points in the box the oracle's episodes visited, labelled by it.

    The box is ``[L_i - f·IQR_i, U_i + f·IQR_i]`` per observation dimension over ``bound_samples``
    observations of the oracle's own episodes (``f = 1.5``), clipped to the env's observation bounds.
    ``(cos θ, sin θ)`` pairs are generated from a uniformly drawn angle in the (widened, clipped to
    ``[-π, π]``) range of the visited angles, so that every sample is a consistent observation.

    Args:
        oracle: deterministic actor, ``"observation"`` -> ``"action"``.
        env_name: a registry name or any env :func:`~torchrl_trees.envs.resolve_env` accepts.
        n_samples: number of labelled points (``n_s``).
        bound_samples: oracle-episode observations used for the box (default: ``n_samples``).
        iqr_factor: the ``f`` above.
        seed: seeds the oracle episodes and the uniform draws.
        batch_size: points per yielded batch (default: all at once).

    Example:
        >>> from torchrl_trees.oracles import load_oracle
        >>> sampler = BoundingBoxSampler(load_oracle("pendulum"), "pendulum", n_samples=2000)
        >>> data = sampler.collect()
        >>> data["observation"].shape, data["action"].shape
        (torch.Size([2000, 3]), torch.Size([2000, 1]))
    """

    def __init__(
        self,
        oracle: TensorDictModuleBase,
        env_name: str,
        *,
        n_samples: int,
        bound_samples: int | None = None,
        iqr_factor: float = 1.5,
        seed: int = 0,
        num_envs: int | None = None,
        batch_size: int | None = None,
        iteration: int = 0,
        replay_buffer: ReplayBuffer | None = None,
    ):
        self.env = resolve_env(env_name)
        self.spec = self.env.spec
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        self.iqr_factor = check_number("iqr_factor", iqr_factor, minimum=0)
        super().__init__(oracle, seed=seed, total_frames=n_samples, frames_per_batch=batch_size or n_samples,
                         replay_buffer=replay_buffer)
        self.bound_samples = int(bound_samples or n_samples)
        self.num_envs = num_envs
        self.iteration = int(iteration)
        self.box: BoundingBox | None = None

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the next pass, the oracle's episodes of its box included."""
        self.box = None
        return super().set_seed(seed)

    def fit_box(self) -> BoundingBox:
        """Run the oracle's episodes and compute the box (done once per seed, on first use)."""
        if self.box is None:
            episodes = EpisodeSampler(self.oracle, self.env, n_samples=self.bound_samples,
                                      num_envs=self.num_envs, seed=self.seed)
            visited = episodes.collect()["observation"]
            self.oracle_queries += visited.shape[0]
            self.env_steps += episodes.env_steps
            self.box = BoundingBox.from_observations(visited, self.spec, self.iqr_factor)
        return self.box

    def iterator(self) -> Iterator[TensorDict]:
        box = self.fit_box()
        generator = torch.Generator().manual_seed(self.seed)
        remaining = self.n_samples
        while remaining > 0:
            n = min(self.frames_per_batch, remaining)
            obs = box.sample(n, generator)
            self.oracle_queries += n
            remaining -= n
            yield self._emit(as_samples(obs, label(self.oracle, obs, self.spec), self.iteration))
