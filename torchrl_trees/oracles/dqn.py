"""DQN training of discrete-action oracles with TorchRL (``QValueActor``, ``DQNLoss``, double DQN).

The Q-network is an :class:`OracleNet` (``head="identity"``); the oracle is its greedy action.
"""

from __future__ import annotations

import logging
import math

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate
from tqdm.auto import tqdm

from torchrl_trees.envs.registry import get_spec
from torchrl_trees.oracles.common import (
    BestActorKeeper,
    TrainResult,
    make_training_env,
    observation_stats,
    shape_reward,
)
from torchrl_trees.oracles.networks import OracleNet

__all__ = ["train_dqn"]

logger = logging.getLogger(__name__)

_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
         ("next", "terminated"), ("next", "done"))


def train_dqn(
    env: str,
    *,
    total_frames: int = 100_000,
    num_envs: int = 4,
    frames_per_batch: int = 16,
    init_random_frames: int = 1_000,
    utd: float = 0.25,
    batch_size: int = 128,
    buffer_size: int = 100_000,
    hidden: tuple[int, ...] = (256, 256),
    lr: float = 5e-4,
    gamma: float = 0.99,
    eps_init: float = 1.0,
    eps_end: float = 0.05,
    eps_frames: int = 20_000,
    target_update: int = 500,
    tau: float | None = None,
    grad_clip: float = 10.0,
    obs_norm: bool = True,
    shaping: str | None = None,
    shaping_scale: float = 1.0,
    eval_interval: int = 5_000,
    eval_episodes: int = 10,
    stop_return: float | None = None,
    seed: int = 0,
    backend: str = "auto",
    out_path=None,
    tb_logger=None,
    progress: bool = True,
    config: dict | None = None,
) -> TrainResult:
    """Train a double-DQN oracle for a discrete-action env; checkpoint the best greedy actor.

    Args:
        env: short env name (discrete actions).
        total_frames / num_envs / frames_per_batch / init_random_frames: collection budget, envs
            stepped together, frames per collector batch, random warm-up frames (also give the
            observation normalisation).
        utd: gradient updates per collected frame.
        batch_size / buffer_size: replay minibatch and capacity.
        hidden: Q-network hidden widths.
        lr / gamma: Adam learning rate and discount.
        eps_init / eps_end / eps_frames: epsilon-greedy schedule (linear over ``eps_frames`` frames).
        target_update: hard target update every this many gradient steps (ignored if ``tau`` is set).
        tau: soft target update rate (``None``: hard updates).
        grad_clip: gradient-norm clip.
        obs_norm: normalise observations by the mean/std of the random warm-up frames (frozen,
            part of the oracle); ``False``: identity.
        shaping / shaping_scale: potential-based training-reward shaping (``common.SHAPINGS``).
        eval_interval / eval_episodes / stop_return: periodic greedy evaluation (true reward, unseen
            seeds), and early stop once its mean reaches ``stop_return``.
        seed / backend / out_path / tb_logger / progress / config: as in
            :func:`~torchrl_trees.oracles.offpolicy.train_offpolicy`.

    Example:
        >>> res = train_dqn("cartpole", total_frames=500, init_random_frames=200, eval_interval=500,
        ...                 eval_episodes=1, progress=False)  # doctest: +SKIP
    """
    spec = get_spec(env)
    if not spec.discrete:
        raise ValueError(f"{spec.name!r} has continuous actions; use SAC or TD3, not DQN")
    if frames_per_batch % num_envs:
        raise ValueError(f"frames_per_batch={frames_per_batch} must be a multiple of num_envs={num_envs}")
    torch.manual_seed(seed)
    train_env = make_training_env(spec.name, num_envs, seed, backend)
    action_spec = train_env.full_action_spec_unbatched[train_env.action_key]

    buffer = ReplayBuffer(storage=LazyTensorStorage(buffer_size), sampler=RandomSampler(),
                          batch_size=batch_size)
    warm = train_env.rollout(max(1, math.ceil(init_random_frames / num_envs)),
                             break_when_any_done=False).reshape(-1)
    loc, scale = observation_stats(warm["observation"], enabled=obs_norm)
    shape_reward(warm, shaping, gamma, shaping_scale)
    buffer.extend(warm.select(*_KEYS))

    net = OracleNet(spec.observation_dim, spec.n_actions, hidden, obs_loc=loc, obs_scale=scale)
    qactor = QValueActor(net, in_keys=["observation"], spec=action_spec, action_space="categorical")
    greedy = EGreedyModule(action_spec, eps_init=eps_init, eps_end=eps_end,
                           annealing_num_steps=max(1, eps_frames))
    policy = TensorDictSequential(qactor, greedy)
    loss = DQNLoss(qactor, loss_function="l2", delay_value=True, double_dqn=True, action_space=action_spec)
    loss.make_value_estimator(gamma=gamma)
    updater = (SoftUpdate(loss, tau=tau) if tau is not None
               else HardUpdate(loss, value_network_update_interval=target_update))
    opt = torch.optim.Adam(loss.parameters(), lr=lr)

    keeper = BestActorKeeper(spec.name, "dqn", net, out_path, episodes=eval_episodes, seed=seed,
                             stop_return=stop_return, tb_logger=tb_logger, config=config)
    collector = Collector(train_env, policy, frames_per_batch=frames_per_batch,
                          auto_register_policy_transforms=False,
                          total_frames=max(total_frames - warm.numel(), frames_per_batch))
    frames, next_eval, credit = warm.numel(), eval_interval, 0.0
    bar = tqdm(total=total_frames, initial=frames, disable=not progress, desc=f"{spec.name} dqn")
    stop = False
    for data in collector:
        data = data.reshape(-1)
        frames += data.numel()
        bar.update(data.numel())
        greedy.step(data.numel())
        shape_reward(data, shaping, gamma, shaping_scale)
        buffer.extend(data.select(*_KEYS))
        credit += utd * data.numel()
        while credit >= 1:
            credit -= 1
            out = loss(buffer.sample())
            opt.zero_grad()
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), grad_clip)
            opt.step()
            updater.step()
        if tb_logger is not None:
            tb_logger.log_scalar("train/epsilon", float(greedy.eps), step=frames)
        if frames >= next_eval or frames >= total_frames:
            next_eval += eval_interval
            stop = keeper.evaluate(frames)
            bar.set_postfix(best=f"{keeper.best:.1f}")
        if stop or frames >= total_frames:
            break
    collector.shutdown()
    bar.close()
    return keeper.result(frames)
