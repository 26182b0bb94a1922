"""Pieces shared by the training loops: env building, reward shaping, normalisation, best-actor keeping."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_trees.envs.factory import make_env
from torchrl_trees.envs.registry import get_spec
from torchrl_trees.oracles.checkpoint import save_checkpoint
from torchrl_trees.oracles.episodes import episode_returns
from torchrl_trees.oracles.networks import OracleNet, num_parameters

__all__ = ["SHAPINGS", "BestActorKeeper", "TrainResult", "make_training_env", "observation_stats", "shape_reward"]

logger = logging.getLogger(__name__)

# Evaluation seeds: training envs are seeded with `seed` (sub-env i gets seed + i); periodic evaluation
# uses EVAL_SEED_OFFSET + ..., and the published benchmark uses BENCHMARK_SEED (never used in training).
EVAL_SEED_OFFSET = 10_000
BENCHMARK_SEED = 1_000_000


def _mountaincar_potential(obs: torch.Tensor) -> torch.Tensor:
    # Mechanical energy of the car, 0.5 v^2 + (0.0025 / 3) sin(3x) (the track's gravity term is
    # -0.0025 cos(3x)), divided by its range between resting in the valley and sitting at the flag
    # (~0.00167), so the potential rises by ~1 from the valley to the goal.
    pos, vel = obs[..., 0], obs[..., 1]
    return (0.5 * vel.square() + (0.0025 / 3) * torch.sin(3 * pos)) / 0.00167


def _swingup_potential(obs: torch.Tensor) -> torch.Tensor:
    # Minus the distance of the pole's energy from the upright-at-rest energy. For the rod of
    # CartPole-SwingUp (half-length l = 0.6, inertia 4/3 m l^2 about the pivot), energy / (m g l) is
    # cos(theta) + (2/3)(l/g) theta_dot^2; upright at rest is 1. Spinning (too much energy) and
    # hanging (too little) both sit below the potential of a controlled swing-up.
    cos, theta_dot = obs[..., 2], obs[..., 4]
    energy = cos + (2.0 / 3.0) * (0.6 / 9.82) * theta_dot.square()
    return -(energy - 1.0).abs()


def _acrobot_potential(obs: torch.Tensor) -> torch.Tensor:
    # Height of the tip above the pivot in link lengths, -cos(t1) - cos(t1 + t2), in [-2, 2]; the
    # episode ends when it exceeds 1.
    c1, s1, c2, s2 = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    return -c1 - (c1 * c2 - s1 * s2)


# name -> potential phi(obs); training reward r + gamma * phi(s') - phi(s) (potential-based shaping,
# which leaves the optimal policy unchanged). Evaluation always uses the true env reward.
SHAPINGS = {"mountaincar_energy": _mountaincar_potential, "swingup_energy": _swingup_potential,
            "acrobot_height": _acrobot_potential}


def shape_reward(data: TensorDictBase, shaping: str | None, gamma: float, scale: float = 1.0) -> None:
    """Add potential-based shaping ``scale * (gamma * phi(s') - phi(s))`` to ``("next", "reward")`` in place.

    ``data`` holds transitions (``"observation"``, ``("next", "observation")``, ``("next", "reward")``
    of shape ``[*B, 1]``). ``shaping=None`` leaves it unchanged.
    """
    if shaping is None:
        return
    if shaping not in SHAPINGS:
        raise ValueError(f"unknown shaping {shaping!r}; valid: {', '.join(SHAPINGS)} or null")
    phi = SHAPINGS[shaping]
    done = data["next", "terminated"].squeeze(-1)
    phi_next = torch.where(done, torch.zeros_like(done, dtype=torch.float32), phi(data["next", "observation"]))
    bonus = scale * (gamma * phi_next - phi(data["observation"]))
    data["next", "reward"] = data["next", "reward"] + bonus.unsqueeze(-1).to(data["next", "reward"].dtype)


def make_training_env(env: str, num_envs: int, seed: int, backend: str = "auto"):
    """A batched TorchRL env of ``num_envs`` copies of ``env`` for training, seeded with ``seed``."""
    if backend == "auto":
        try:
            return make_env(env, batch_size=num_envs, backend="torch", seed=seed)
        except ValueError:
            backend = "gym"
    return make_env(env, batch_size=num_envs, backend=backend, seed=seed)


def observation_stats(
    obs: torch.Tensor, min_scale: float = 1e-3, enabled: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std (clamped to ``min_scale``) over all leading dims of ``obs [..., D]``.

    ``enabled=False`` returns the identity normalisation (zeros, ones).
    """
    flat = obs.reshape(-1, obs.shape[-1]).float()
    if not enabled:
        return torch.zeros(flat.shape[-1]), torch.ones(flat.shape[-1])
    return flat.mean(0), flat.std(0).nan_to_num(1.0).clamp_min(min_scale)


@dataclass
class TrainResult:
    """What a training run produced.

    Attributes:
        path: the best checkpoint written (``None`` if no evaluation ran).
        best_return: mean evaluation return of that checkpoint.
        frames: env frames collected.
        wall_time_s: training wall time.
        history: ``(frames, mean_return)`` of every evaluation.
    """

    path: Path | None
    best_return: float
    frames: int
    wall_time_s: float
    history: list[tuple[int, float]] = field(default_factory=list)


class BestActorKeeper:
    """Evaluate the deterministic actor periodically and checkpoint it whenever it beats the best.

    Args:
        env: short env name.
        algorithm: algorithm name stored in the checkpoint.
        net: the :class:`OracleNet` that *is* the deterministic oracle (trained in place).
        path: where the best checkpoint goes (atomic writes).
        episodes: evaluation episodes per evaluation (true reward, gymnasium envs).
        seed: training seed (evaluation seeds are derived from it, disjoint from training seeds).
        stop_return: stop early once an evaluation mean reaches this (``None``: never).
        tb_logger: optional ``torchrl.record.loggers`` logger.
        config: plain-value training config stored in the metadata.
    """

    def __init__(self, env, algorithm, net: OracleNet, path, *, episodes=10, seed=0,
                 stop_return=None, tb_logger=None, config=None):
        self.env, self.algorithm, self.net = get_spec(env).name, algorithm, net
        self.path = None if path is None else Path(path)
        self.episodes, self.seed, self.stop_return = int(episodes), int(seed), stop_return
        self.tb_logger, self.config = tb_logger, dict(config or {})
        self.best = -math.inf
        self.best_path: Path | None = None
        self.history: list[tuple[int, float]] = []
        self.start = time.perf_counter()
        self._n_eval = 0

    def evaluate(self, frames: int) -> bool:
        """Evaluate now (after ``frames`` env frames); return ``True`` when training should stop."""
        from torchrl_trees.oracles.actor import oracle_actor

        self.net.eval()
        actor = oracle_actor(self.net, self.env)
        seed = EVAL_SEED_OFFSET + 1000 * self.seed + self.episodes * self._n_eval
        self._n_eval += 1
        returns = episode_returns(actor, self.env, self.episodes, seed=seed)
        self.net.train()
        mean, std = float(returns.mean()), float(returns.std()) if len(returns) > 1 else 0.0
        self.history.append((int(frames), mean))
        if self.tb_logger is not None:
            self.tb_logger.log_scalar("eval/return_mean", mean, step=int(frames))
            self.tb_logger.log_scalar("eval/return_std", std, step=int(frames))
        logger.info("%s %s: %d frames, eval return %.1f ± %.1f (best %.1f)",
                    self.env, self.algorithm, frames, mean, std, self.best)
        if mean > self.best:
            self.best = mean
            if self.path is not None:
                meta = {
                    "frames": int(frames),
                    "wall_time_s": float(time.perf_counter() - self.start),
                    "eval_return_mean": mean,
                    "eval_return_std": std,
                    "eval_episodes": self.episodes,
                    "eval_seed": seed,
                    "num_parameters": num_parameters(self.net),
                    "torch_version": torch.__version__,
                    "config": self.config,
                }
                self.best_path = save_checkpoint(self.path, self.net, env=self.env,
                                                 algorithm=self.algorithm, metadata=meta)
        return self.stop_return is not None and mean >= self.stop_return

    def result(self, frames: int) -> TrainResult:
        return TrainResult(self.best_path, self.best, int(frames),
                           time.perf_counter() - self.start, list(self.history))
