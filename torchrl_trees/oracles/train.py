"""One entry point for training an oracle, and the final 100-episode benchmark of a checkpoint."""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from torchrl_trees._io import atomic_write
from torchrl_trees.envs.registry import get_spec
from torchrl_trees.oracles.checkpoint import FORMAT, load_checkpoint, load_oracle, zoo_path
from torchrl_trees.oracles.common import BENCHMARK_SEED, TrainResult
from torchrl_trees.oracles.episodes import episode_returns

__all__ = ["ALGORITHMS", "MIN_RETURNS", "benchmark_checkpoint", "ship_checkpoint", "train_oracle"]

logger = logging.getLogger(__name__)

ALGORITHMS = ("ppo", "dqn", "td3", "sac")

# The minimum mean return over 100 unseen-seed episodes a shipped oracle must reach (issue 5): the
# level of the paper's own oracles measured here (gymnasium 1.4), or of an SB3 TD3 for pendulum.
MIN_RETURNS = {
    "acrobot": -75.0,
    "cartpole": 495.0,
    "cartpole_swingup": 850.0,
    "lunarlander": 240.0,
    "mountaincar": -106.0,
    "mountaincar_continuous": 92.0,
    "pendulum": -155.0,
}


def train_oracle(env: str, algorithm: str, **hyperparameters) -> TrainResult:
    """Train an oracle for ``env`` with ``algorithm`` (one of :data:`ALGORITHMS`).

    ``hyperparameters`` go to :func:`~torchrl_trees.oracles.ppo.train_ppo`,
    :func:`~torchrl_trees.oracles.dqn.train_dqn` or
    :func:`~torchrl_trees.oracles.offpolicy.train_offpolicy` (``td3``/``sac``); an unknown name raises.

    Example:
        >>> res = train_oracle("cartpole", "ppo", total_frames=512, num_envs=2,
        ...                    eval_interval=512, eval_episodes=1, progress=False)  # doctest: +SKIP
    """
    spec = get_spec(env)
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; valid: {', '.join(ALGORITHMS)}")
    if spec.discrete and algorithm in ("td3", "sac"):
        raise ValueError(f"{spec.name!r} has discrete actions: use oracle=ppo or oracle=dqn")
    if not spec.discrete and algorithm in ("ppo", "dqn"):
        raise ValueError(f"{spec.name!r} has continuous actions: use oracle=td3 or oracle=sac")
    if "hidden" in hyperparameters:
        hyperparameters["hidden"] = tuple(int(h) for h in hyperparameters["hidden"])
    if algorithm == "ppo":
        from torchrl_trees.oracles.ppo import train_ppo as fn
    elif algorithm == "dqn":
        from torchrl_trees.oracles.dqn import train_dqn as fn
    else:
        from torchrl_trees.oracles.offpolicy import train_offpolicy

        def fn(env, **kw):
            return train_offpolicy(env, algorithm, **kw)
    try:
        return fn(spec.name, **hyperparameters)
    except TypeError as err:
        if "unexpected keyword" in str(err):
            raise TypeError(f"{algorithm}: {err}; see conf/oracle/{algorithm}.yaml for its options") from err
        raise


def benchmark_checkpoint(path, *, episodes: int = 100, seed: int = BENCHMARK_SEED,
                         wall_time_s: float | None = None) -> dict:
    """Evaluate a checkpoint on ``episodes`` unseen-seed episodes and store the figures in it.

    Writes ``benchmark_return_mean/std``, ``benchmark_episodes``, ``benchmark_seed`` (and, if given,
    ``wall_time_s`` = the whole training run, keeping the time to the best checkpoint as
    ``wall_time_to_best_s``) into the checkpoint's metadata, atomically. Returns the metadata.
    """
    ckpt = load_checkpoint(path)
    actor = load_oracle(path)
    returns = episode_returns(actor, ckpt["env"], episodes, seed=seed)
    meta = dict(ckpt["metadata"])
    meta.update(benchmark_return_mean=float(returns.mean()), benchmark_return_std=float(returns.std()),
                benchmark_episodes=int(episodes), benchmark_seed=int(seed))
    if wall_time_s is not None:  # the whole run's wall time; the keeper recorded the time to the best
        meta.setdefault("wall_time_to_best_s", meta.get("wall_time_s"))
        meta["wall_time_s"] = float(wall_time_s)
    ckpt["metadata"] = meta
    assert ckpt["format"] == FORMAT
    path = Path(path)
    atomic_write(path, lambda f: torch.save(ckpt, f))
    return meta


def ship_checkpoint(path, *, force: bool = False) -> Path:
    """Copy a benchmarked checkpoint into the package zoo if it meets :data:`MIN_RETURNS`.

    Raises ``ValueError`` when it was never benchmarked or falls short (unless ``force``).
    """
    ckpt = load_checkpoint(path)
    mean = ckpt["metadata"].get("benchmark_return_mean")
    if mean is None:
        raise ValueError(f"{str(path)!r} was not benchmarked; run benchmark_checkpoint() first")
    minimum = MIN_RETURNS[ckpt["env"]]
    if mean < minimum and not force:
        raise ValueError(f"{ckpt['env']}: benchmark return {mean:.1f} is below the minimum {minimum}")
    data = Path(path).read_bytes()
    return atomic_write(zoo_path(ckpt["env"]), lambda f: f.write(data))
