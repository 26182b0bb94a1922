"""Off-policy training of continuous-action oracles with TorchRL: SAC (``SACLoss``) and TD3 (``TD3Loss``).

One explicit loop: a ``torchrl.collectors.Collector`` fills a uniform replay buffer, each collected
frame is followed by ``utd`` gradient updates, target nets follow by ``SoftUpdate``, and the
deterministic actor (an :class:`OracleNet`) is evaluated and checkpointed periodically.
"""

from __future__ import annotations

import logging
import math

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import AdditiveGaussianModule, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss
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

__all__ = ["QNet", "train_offpolicy"]

logger = logging.getLogger(__name__)


class QNet(nn.Module):
    """Critic ``(observation [*B, D], action [*B, A]) -> Q [*B, 1]`` with frozen obs normalisation."""

    def __init__(self, obs_dim, action_dim, hidden, obs_loc, obs_scale, action_scale):
        super().__init__()
        self.register_buffer("obs_loc", torch.as_tensor(obs_loc, dtype=torch.float32).clone())
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32).clone())
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32).clone())
        layers, width = [], obs_dim + action_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, observation, action):
        x = torch.cat([(observation - self.obs_loc) / self.obs_scale, action / self.action_scale], -1)
        return self.mlp(x)


class _Raw(nn.Module):
    """The MLP outputs of an :class:`OracleNet` (its head skipped), for SAC's loc/scale."""

    def __init__(self, net: OracleNet):
        super().__init__()
        self.net = net

    def forward(self, obs):
        return self.net.raw(obs)


def train_offpolicy(
    env: str,
    algorithm: str = "sac",
    *,
    total_frames: int = 20_000,
    num_envs: int = 4,
    frames_per_batch: int = 100,
    init_random_frames: int = 1_000,
    utd: float = 1.0,
    batch_size: int = 256,
    buffer_size: int = 100_000,
    hidden: tuple[int, ...] = (256, 256),
    lr_actor: float = 3e-4,
    lr_critic: float = 3e-4,
    gamma: float = 0.99,
    tau: float = 0.005,
    alpha_init: float = 1.0,
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    exploration_sigma: float = 0.1,
    policy_delay: int = 2,
    obs_norm: bool = True,
    shaping: str | None = None,
    shaping_scale: float = 1.0,
    eval_interval: int = 2_000,
    eval_episodes: int = 10,
    stop_return: float | None = None,
    seed: int = 0,
    backend: str = "auto",
    out_path=None,
    tb_logger=None,
    progress: bool = True,
    config: dict | None = None,
) -> TrainResult:
    """Train a SAC or TD3 oracle for a continuous-action env; checkpoint the best deterministic actor.

    Args:
        env: short env name (continuous actions).
        algorithm: ``"sac"`` or ``"td3"``.
        total_frames: env frames to collect (random warm-up included).
        num_envs: envs stepped together by the collector.
        frames_per_batch: frames per collector batch (all envs together).
        init_random_frames: uniformly random frames collected first (also give the obs normalisation).
        utd: gradient updates per collected frame.
        batch_size / buffer_size: replay minibatch and capacity.
        hidden: hidden widths of actor and critics.
        lr_actor / lr_critic: Adam learning rates (SAC's temperature uses ``lr_critic``).
        gamma / tau: discount and target-network soft-update rate.
        alpha_init: SAC's initial entropy temperature (auto-tuned).
        policy_noise / noise_clip / exploration_sigma / policy_delay: TD3's target smoothing noise,
            its clip, the std of the exploration noise (fraction of the action range / 2), and the
            actor update period.
        obs_norm: normalise observations by the mean/std of the random warm-up frames (frozen,
            part of the oracle); ``False``: identity.
        shaping / shaping_scale: potential-based training-reward shaping (``common.SHAPINGS``).
        eval_interval / eval_episodes: evaluate the deterministic actor every ``eval_interval`` frames
            on ``eval_episodes`` gymnasium episodes with unseen seeds (true reward).
        stop_return: stop once an evaluation mean reaches it.
        seed: seeds torch and the training envs.
        backend: env backend for training (``"auto"``: pure torch where available).
        out_path: best checkpoint path (``None``: keep nothing on disk).
        tb_logger: optional ``torchrl.record.loggers`` logger.
        progress: show a tqdm bar.
        config: plain config stored in the checkpoint metadata.

    Returns:
        :class:`~torchrl_trees.oracles.common.TrainResult`.

    Example:
        >>> res = train_offpolicy("pendulum", "td3", total_frames=400, init_random_frames=200,
        ...                       eval_interval=400, eval_episodes=1, progress=False)  # doctest: +SKIP
    """
    spec = get_spec(env)
    if spec.discrete:
        raise ValueError(f"{spec.name!r} has discrete actions; use DQN or PPO, not {algorithm!r}")
    if algorithm not in ("sac", "td3"):
        raise ValueError(f"algorithm must be 'sac' or 'td3', got {algorithm!r}")
    if frames_per_batch % num_envs:
        raise ValueError(f"frames_per_batch={frames_per_batch} must be a multiple of num_envs={num_envs}")
    torch.manual_seed(seed)
    train_env = make_training_env(spec.name, num_envs, seed, backend)
    action_spec = train_env.full_action_spec_unbatched[train_env.action_key]
    low = torch.as_tensor(spec.action_low, dtype=torch.float32)
    high = torch.as_tensor(spec.action_high, dtype=torch.float32)
    n_act, obs_dim = len(spec.action_low), spec.observation_dim

    # Warm-up with uniformly random actions: seeds the buffer and gives the obs normalisation.
    buffer = ReplayBuffer(storage=LazyTensorStorage(buffer_size), sampler=RandomSampler(),
                          batch_size=batch_size)
    warm_steps = max(1, math.ceil(init_random_frames / num_envs))
    warm = train_env.rollout(warm_steps, break_when_any_done=False).reshape(-1)
    loc, scale = observation_stats(warm["observation"], enabled=obs_norm)
    shape_reward(warm, shaping, gamma, shaping_scale)
    buffer.extend(warm.select("observation", "action", ("next", "observation"), ("next", "reward"),
                              ("next", "terminated"), ("next", "done")))

    def critic():
        return ValueOperator(QNet(obs_dim, n_act, hidden, loc, scale, (high - low) / 2),
                             in_keys=["observation", "action"])

    if algorithm == "sac":
        net = OracleNet(obs_dim, 2 * n_act, hidden, head="tanh_mean", action_low=low,
                        action_high=high, obs_loc=loc, obs_scale=scale)
        actor = ProbabilisticActor(
            TensorDictModule(nn.Sequential(_Raw(net), NormalParamExtractor()),
                             in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
            distribution_kwargs={"low": low, "high": high}, return_log_prob=False,
        )
        loss = SACLoss(actor, critic(), num_qvalue_nets=2, loss_function="l2", alpha_init=alpha_init,
                       action_spec=action_spec)
        policy = actor
        opt_alpha = torch.optim.Adam([loss.log_alpha], lr=lr_critic)
    else:
        net = OracleNet(obs_dim, n_act, hidden, head="tanh", action_low=low, action_high=high,
                        obs_loc=loc, obs_scale=scale)
        actor = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
        loss = TD3Loss(actor, critic(), action_spec=action_spec, num_qvalue_nets=2,
                       policy_noise=policy_noise, noise_clip=noise_clip, loss_function="l2")
        noise = AdditiveGaussianModule(action_spec, sigma_init=exploration_sigma,
                                       sigma_end=exploration_sigma, annealing_num_steps=1)
        policy = TensorDictSequential(actor, noise)
        opt_alpha = None
    loss.make_value_estimator(gamma=gamma)
    updater = SoftUpdate(loss, tau=tau)
    opt_actor = torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), lr=lr_actor)
    opt_critic = torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()), lr=lr_critic)

    keeper = BestActorKeeper(spec.name, algorithm, net, out_path, episodes=eval_episodes, seed=seed,
                             stop_return=stop_return, tb_logger=tb_logger, config=config)
    collector = Collector(train_env, policy, frames_per_batch=frames_per_batch,
                          auto_register_policy_transforms=False,
                          total_frames=max(total_frames - warm.numel(), frames_per_batch))
    frames, n_updates, next_eval, update_credit = warm.numel(), 0, eval_interval, 0.0
    bar = tqdm(total=total_frames, initial=frames, disable=not progress, desc=f"{spec.name} {algorithm}")
    stop = False
    for data in collector:
        data = data.reshape(-1)
        frames += data.numel()
        bar.update(data.numel())
        shape_reward(data, shaping, gamma, shaping_scale)
        buffer.extend(data.select("observation", "action", ("next", "observation"), ("next", "reward"),
                                  ("next", "terminated"), ("next", "done")))
        update_credit += utd * data.numel()
        while update_credit >= 1:
            update_credit -= 1
            batch = buffer.sample()
            n_updates += 1
            if algorithm == "sac":
                out = loss(batch)
                total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
                opt_actor.zero_grad(), opt_critic.zero_grad(), opt_alpha.zero_grad()
                total.backward()
                opt_actor.step(), opt_critic.step(), opt_alpha.step()
            else:
                q_loss, _ = loss.value_loss(batch)
                opt_critic.zero_grad()
                q_loss.backward()
                opt_critic.step()
                if n_updates % policy_delay == 0:
                    a_loss, _ = loss.actor_loss(batch)
                    opt_actor.zero_grad()
                    a_loss.backward()
                    opt_actor.step()
            updater.step()
        collector.update_policy_weights_()
        if tb_logger is not None and n_updates:
            tb_logger.log_scalar("train/reward_mean", float(data["next", "reward"].mean()), step=frames)
        if frames >= next_eval or frames >= total_frames:
            next_eval += eval_interval
            stop = keeper.evaluate(frames)
            bar.set_postfix(best=f"{keeper.best:.1f}")
        if stop or frames >= total_frames:
            break
    collector.shutdown()
    bar.close()
    return keeper.result(frames)
