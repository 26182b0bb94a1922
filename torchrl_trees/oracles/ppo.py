"""PPO training of discrete-action oracles with TorchRL (``ClipPPOLoss``, ``GAE``).

The policy's logits come from an :class:`OracleNet` (``head="identity"``); the oracle is the argmax.
"""

from __future__ import annotations

import logging
import math

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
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

__all__ = ["train_ppo"]

logger = logging.getLogger(__name__)


def train_ppo(
    env: str,
    *,
    total_frames: int = 200_000,
    num_envs: int = 8,
    rollout_steps: int = 128,
    init_random_frames: int = 1_000,
    epochs: int = 4,
    minibatches: int = 4,
    hidden: tuple[int, ...] = (64, 64),
    activation: str = "tanh",
    lr: float = 2.5e-4,
    anneal_lr: bool = True,
    gamma: float = 0.99,
    gae_lambda: float = 0.95,
    clip_epsilon: float = 0.2,
    entropy_coeff: float = 0.01,
    critic_coeff: float = 0.5,
    grad_clip: float = 0.5,
    obs_norm: bool = True,
    shaping: str | None = None,
    shaping_scale: float = 1.0,
    eval_interval: int = 10_000,
    eval_episodes: int = 10,
    stop_return: float | None = None,
    seed: int = 0,
    backend: str = "auto",
    out_path=None,
    tb_logger=None,
    progress: bool = True,
    config: dict | None = None,
) -> TrainResult:
    """Train a PPO oracle for a discrete-action env; checkpoint the best greedy actor.

    Args:
        env: short env name (discrete actions).
        total_frames: env frames to collect.
        num_envs / rollout_steps: envs stepped together and steps per env per PPO batch.
        init_random_frames: random frames used only for the observation normalisation.
        epochs / minibatches: passes over each batch and minibatches per pass.
        hidden / activation: policy and value MLPs.
        lr / anneal_lr: Adam learning rate, linearly annealed to 0 if ``anneal_lr``.
        gamma / gae_lambda: discount and GAE lambda.
        clip_epsilon / entropy_coeff / critic_coeff / grad_clip: PPO clip range, entropy bonus,
            value-loss weight, gradient-norm clip.
        obs_norm: normalise observations by the mean/std of the random warm-up frames (frozen,
            part of the oracle); ``False``: identity.
        shaping / shaping_scale: potential-based training-reward shaping (``common.SHAPINGS``).
        eval_interval / eval_episodes / stop_return / seed / backend / out_path / tb_logger /
            progress / config: as in :func:`~torchrl_trees.oracles.dqn.train_dqn`.

    Example:
        >>> res = train_ppo("cartpole", total_frames=512, num_envs=2, rollout_steps=128,
        ...                 eval_interval=512, eval_episodes=1, progress=False)  # doctest: +SKIP
    """
    spec = get_spec(env)
    if not spec.discrete:
        raise ValueError(f"{spec.name!r} has continuous actions; train_ppo supports discrete envs only")
    torch.manual_seed(seed)
    train_env = make_training_env(spec.name, num_envs, seed, backend)
    warm = train_env.rollout(max(1, math.ceil(init_random_frames / num_envs)), break_when_any_done=False)
    loc, scale = observation_stats(warm["observation"], enabled=obs_norm)

    net = OracleNet(spec.observation_dim, spec.n_actions, hidden, activation, obs_loc=loc, obs_scale=scale)
    value_net = OracleNet(spec.observation_dim, 1, hidden, activation, obs_loc=loc, obs_scale=scale)
    with torch.no_grad():  # small last layers, as in the PPO implementation details
        net.mlp[-1].weight.mul_(0.01)
        net.mlp[-1].bias.zero_()
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"], distribution_class=torch.distributions.Categorical,
        spec=train_env.full_action_spec[train_env.action_key], return_log_prob=True,
    )
    critic = ValueOperator(value_net, in_keys=["observation"])
    advantage = GAE(gamma=gamma, lmbda=gae_lambda, value_network=critic, average_gae=False)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff,
                       critic_coeff=critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    opt = torch.optim.Adam(loss.parameters(), lr=lr, eps=1e-5)

    frames_per_batch = num_envs * rollout_steps
    n_batches = max(1, total_frames // frames_per_batch)
    keeper = BestActorKeeper(spec.name, "ppo", net, out_path, episodes=eval_episodes, seed=seed,
                             stop_return=stop_return, tb_logger=tb_logger, config=config)
    collector = Collector(train_env, actor, frames_per_batch=frames_per_batch,
                          auto_register_policy_transforms=False,
                          total_frames=n_batches * frames_per_batch)
    frames, next_eval = 0, eval_interval
    bar = tqdm(total=n_batches * frames_per_batch, disable=not progress, desc=f"{spec.name} ppo")
    mb_size = frames_per_batch // minibatches
    stop = False
    for i, data in enumerate(collector):
        frames += data.numel()
        bar.update(data.numel())
        shape_reward(data, shaping, gamma, shaping_scale)
        if anneal_lr:
            for group in opt.param_groups:
                group["lr"] = lr * (1 - i / n_batches)
        for _ in range(epochs):
            with torch.no_grad():
                advantage(data)
            flat = data.reshape(-1)
            perm = torch.randperm(flat.numel())
            for j in range(minibatches):
                out = loss(flat[perm[j * mb_size:(j + 1) * mb_size]])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), grad_clip)
                opt.step()
        collector.update_policy_weights_()
        if tb_logger is not None:
            tb_logger.log_scalar("train/reward_mean", float(data["next", "reward"].mean()), step=frames)
        if frames >= next_eval or i == n_batches - 1:
            next_eval += eval_interval
            stop = keeper.evaluate(frames)
            bar.set_postfix(best=f"{keeper.best:.1f}")
        if stop:
            break
    collector.shutdown()
    bar.close()
    return keeper.result(frames)
