"""Builders for examples/train_oracle.py: config, env, networks, losses, replay, checkpoint keeper,
and the training state that lets an interrupted run go on (``resume=true``).

Each ``make_*`` function builds one algorithm's parts (:class:`Learner`); the training loop, the same
for every algorithm, lives in the script.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from itertools import pairwise
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import (
    AdditiveGaussianModule,
    EGreedyModule,
    ProbabilisticActor,
    QValueActor,
    TanhNormal,
    ValueOperator,
)
from torchrl.objectives import ClipPPOLoss, DQNLoss, HardUpdate, SACLoss, SoftUpdate, TD3Loss
from torchrl.objectives.value import GAE
from train_oracle_shaping import check_shaping

from torchrl_trees._io import MiB, atomic_write, safe_torch_load
from torchrl_trees.envs import get_spec, make_env
from torchrl_trees.oracles import (
    BENCHMARK_SEED,
    MIN_RETURNS,
    OracleNet,
    load_checkpoint,
    load_oracle,
    oracle_actor,
    save_checkpoint,
    zoo_path,
)
from torchrl_trees.oracles.networks import num_parameters
from torchrl_trees.rollout import evaluate

log = logging.getLogger("train_oracle")

ALGORITHMS = ("ppo", "dqn", "td3", "sac")
# The env's budget and evaluation block (conf/env/<env>.yaml `train:`), with defaults for what it omits.
TRAIN_DEFAULTS = {"total_frames": None, "eval_interval": None, "eval_episodes": 10, "stop_return": None,
                  "shaping": None, "shaping_scale": 1.0}
# Periodic evaluations use seeds from EVAL_SEED_OFFSET on; training envs use seed + i, the final
# benchmark BENCHMARK_SEED.
EVAL_SEED_OFFSET = 10_000
REPLAY_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
               ("next", "terminated"), ("next", "done"))


# --- config -------------------------------------------------------------------------------------

def hyperparameters(cfg: DictConfig) -> dict:
    """oracle/<algo>.yaml < env.train < env.<algo>, as plain values (``algorithm``/``path`` dropped).

    Raises ``ValueError`` for an algorithm that does not fit the env's actions, an option the
    algorithm does not know, or a missing budget.
    """
    spec, algo = get_spec(cfg.env.name), cfg.oracle.algorithm
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGORITHMS)}")
    if spec.discrete and algo in ("td3", "sac"):
        raise ValueError(f"{spec.name!r} has discrete actions: use oracle=ppo or oracle=dqn")
    if not spec.discrete and algo in ("ppo", "dqn"):
        raise ValueError(f"{spec.name!r} has continuous actions: use oracle=td3 or oracle=sac")
    oracle = OmegaConf.to_container(cfg.oracle, resolve=True)
    oracle.pop("algorithm"), oracle.pop("path", None)
    hp = {**TRAIN_DEFAULTS, **oracle}
    for key in ("train", algo):
        if cfg.env.get(key) is not None:
            extra = OmegaConf.to_container(cfg.env[key], resolve=True)
            unknown = set(extra) - set(hp)
            if unknown:
                raise ValueError(
                    f"env.{key} of {spec.name!r} sets {sorted(unknown)}, unknown to {algo}; valid: "
                    f"{', '.join(sorted(hp))} (see conf/oracle/{algo}.yaml)")
            hp.update(extra)
    missing = [k for k in ("total_frames", "eval_interval") if hp[k] is None]
    if missing:
        raise ValueError(f"set env.train.{missing[0]} (conf/env/{spec.name}.yaml or the command line)")
    check_shaping(hp["shaping"])
    if "frames_per_batch" in hp and hp["frames_per_batch"] % hp["num_envs"]:
        raise ValueError(f"frames_per_batch={hp['frames_per_batch']} must be a multiple of "
                         f"num_envs={hp['num_envs']}")
    hp["hidden"] = tuple(int(h) for h in hp["hidden"])
    return hp


def make_logger(backend: str | None, exp_name: str, log_dir: str):
    """A ``torchrl.record.loggers`` logger (``"tensorboard"``, ``"csv"``) or ``None``."""
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name, log_dir=log_dir)
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name, log_dir=log_dir)
    if backend is not None:
        raise ValueError(f"logger.backend must be tensorboard, csv or null, got {backend!r}")
    return None


# --- env and warm-up ----------------------------------------------------------------------------

def make_train_env(name: str, num_envs: int, seed: int, backend: str = "auto"):
    """``num_envs`` batched copies of ``name`` (pure torch where available for ``"auto"``), seeded."""
    if backend == "auto":
        try:
            return make_env(name, batch_size=num_envs, backend="torch", seed=seed)
        except ValueError:
            backend = "gym"
    return make_env(name, batch_size=num_envs, backend=backend, seed=seed)


def warm_up(env, frames: int) -> TensorDictBase:
    """At least ``frames`` uniformly random frames, ``[num_envs, T]``."""
    return env.rollout(max(1, math.ceil(frames / env.batch_size.numel())), break_when_any_done=False)


def observation_stats(obs: torch.Tensor, min_scale: float = 1e-3, enabled: bool = True):
    """Mean and std (clamped to ``min_scale``) over the leading dims of ``obs [..., D]``.

    ``enabled=False`` gives the identity normalisation (zeros, ones).
    """
    flat = obs.reshape(-1, obs.shape[-1]).float()
    if not enabled:
        return torch.zeros(flat.shape[-1]), torch.ones(flat.shape[-1])
    return flat.mean(0), flat.std(0).nan_to_num(1.0).clamp_min(min_scale)


# --- algorithms ---------------------------------------------------------------------------------

@dataclass
class Learner:
    """One algorithm's parts, as the training loop uses them.

    Attributes:
        net: the :class:`OracleNet` that *is* the deterministic oracle (trained in place).
        policy: what the collector runs (sampling or exploration noise included).
        loss: the TorchRL loss module.
        optimizers: name -> optimizer.
        frames_per_batch: frames per collector batch (all envs together).
        start_frames: frames counted before the collector starts (replay warm-up frames).
        total_frames: the loop stops once this many frames are counted.
        buffer: replay buffer (off-policy algorithms).
        advantage: GAE module (PPO).
        target_updater: target-network updater (off-policy algorithms).
        exploration: module whose annealing steps with the frames (DQN's epsilon-greedy).
    """

    net: OracleNet
    policy: nn.Module
    loss: nn.Module
    optimizers: dict
    frames_per_batch: int
    start_frames: int
    total_frames: int
    buffer: ReplayBuffer | None = None
    advantage: nn.Module | None = None
    target_updater: object | None = None
    exploration: nn.Module | None = None

    def state_dict(self) -> dict:
        """What training changes, as tensors and plain values (``torch.load(weights_only=True)`` reads it).

        ``"loss"``: every network of the loss (actor, critics, their targets, SAC's ``log_alpha``;
        the frozen normalisation buffers included); ``"policy"``: the collector's policy (the actor
        again, and the exploration module's annealed epsilon or sigma); ``"optimizers"``; the hard
        target updater's step ``"counter"``; ``"replay"``: the filled rows of the replay buffer
        (``"transitions"``, flat keys such as ``"next.observation"``) and its writer's cursor.
        """
        state = {"loss": self.loss.state_dict(), "policy": self.policy.state_dict(),
                 "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()}}
        if isinstance(self.target_updater, HardUpdate):
            state["target_updater"] = {"counter": int(self.target_updater.counter)}
        if self.buffer is not None:
            rows = self.buffer.storage.get(slice(0, len(self.buffer)))  # views: clone, or the whole storage is saved
            state["replay"] = {"transitions": rows.flatten_keys(".").clone().to_dict(),
                               "writer": dict(self.buffer.writer.state_dict())}
        return state

    def load_state_dict(self, state: dict) -> None:
        """Put back what :meth:`state_dict` returned (in place: the optimisers keep their parameters)."""
        self.loss.load_state_dict(state["loss"])
        self.policy.load_state_dict(state["policy"])
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(state["optimizers"][name])
        if isinstance(self.target_updater, HardUpdate):
            self.target_updater.counter = int(state["target_updater"]["counter"])
        if self.buffer is not None:
            transitions = state["replay"]["transitions"]
            n = len(next(iter(transitions.values())))
            self.buffer.empty()
            self.buffer.extend(TensorDict(transitions, batch_size=[n]).unflatten_keys("."))
            self.buffer.writer.load_state_dict(state["replay"]["writer"])


def make_learner(algorithm: str, spec, env, warm: TensorDictBase, loc, scale, hp: dict) -> Learner:
    """Build ``algorithm``'s parts for the env ``spec`` on the batched ``env``.

    ``warm`` holds the random warm-up frames ``[num_envs, T]`` (reward already shaped) and ``loc``,
    ``scale`` the frozen observation normalisation they gave; off-policy algorithms start their
    replay buffer with them.
    """
    if algorithm == "ppo":
        return make_ppo(spec, env, loc, scale, hp)
    if algorithm == "dqn":
        return make_dqn(spec, env, warm, loc, scale, hp)
    return make_offpolicy(algorithm, spec, env, warm, loc, scale, hp)


def make_replay_buffer(warm: TensorDictBase, hp: dict) -> ReplayBuffer:
    """A uniform replay buffer of ``buffer_size`` transitions, holding the warm-up frames."""
    buffer = ReplayBuffer(storage=LazyTensorStorage(hp["buffer_size"]), sampler=RandomSampler(),
                          batch_size=hp["batch_size"])
    buffer.extend(warm.reshape(-1).select(*REPLAY_KEYS))
    return buffer


def make_ppo(spec, env, loc, scale, hp) -> Learner:
    """PPO (``ClipPPOLoss`` + ``GAE``), discrete actions: the oracle is the argmax of the logits.

    The warm-up frames only give the normalisation; ``total_frames`` counts collected frames, rounded
    down to whole batches of ``num_envs * rollout_steps`` (at least one).
    """
    hidden, activation = hp["hidden"], hp["activation"]
    net = OracleNet(spec.observation_dim, spec.n_actions, hidden, activation, obs_loc=loc, obs_scale=scale)
    value_net = OracleNet(spec.observation_dim, 1, hidden, activation, obs_loc=loc, obs_scale=scale)
    with torch.no_grad():  # small last layers, as in the PPO implementation details
        net.mlp[-1].weight.mul_(0.01)
        net.mlp[-1].bias.zero_()
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"], distribution_class=torch.distributions.Categorical,
        spec=env.full_action_spec[env.action_key], return_log_prob=True,
    )
    critic = ValueOperator(value_net, in_keys=["observation"])
    advantage = GAE(gamma=hp["gamma"], lmbda=hp["gae_lambda"], value_network=critic, average_gae=False)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=hp["clip_epsilon"], entropy_coeff=hp["entropy_coeff"],
                       critic_coeff=hp["critic_coeff"], loss_critic_type="l2", normalize_advantage=True)
    optimizer = torch.optim.Adam(loss.parameters(), lr=hp["lr"], eps=1e-5)
    frames_per_batch = hp["num_envs"] * hp["rollout_steps"]
    total = max(1, hp["total_frames"] // frames_per_batch) * frames_per_batch
    return Learner(net, actor, loss, {"all": optimizer}, frames_per_batch, 0, total, advantage=advantage)


def make_dqn(spec, env, warm, loc, scale, hp) -> Learner:
    """Double DQN (``QValueActor`` + ``DQNLoss``), discrete actions: the oracle is the greedy action.

    The warm-up frames count towards ``total_frames``; exploration is epsilon-greedy, annealed
    linearly over ``eps_frames`` frames; the target net follows by hard updates every
    ``target_update`` gradient steps, or by soft updates at rate ``tau`` when that is set.
    """
    action_spec = env.full_action_spec_unbatched[env.action_key]
    net = OracleNet(spec.observation_dim, spec.n_actions, hp["hidden"], obs_loc=loc, obs_scale=scale)
    qactor = QValueActor(net, in_keys=["observation"], spec=action_spec, action_space="categorical")
    greedy = EGreedyModule(action_spec, eps_init=hp["eps_init"], eps_end=hp["eps_end"],
                           annealing_num_steps=max(1, hp["eps_frames"]))
    loss = DQNLoss(qactor, loss_function="l2", delay_value=True, double_dqn=True, action_space=action_spec)
    loss.make_value_estimator(gamma=hp["gamma"])
    updater = (SoftUpdate(loss, tau=hp["tau"]) if hp["tau"] is not None
               else HardUpdate(loss, value_network_update_interval=hp["target_update"]))
    optimizer = torch.optim.Adam(loss.parameters(), lr=hp["lr"])
    return Learner(net, TensorDictSequential(qactor, greedy), loss, {"all": optimizer},
                   hp["frames_per_batch"], warm.numel(), hp["total_frames"],
                   buffer=make_replay_buffer(warm, hp), target_updater=updater, exploration=greedy)


class QNet(nn.Module):
    """Critic ``(observation [*B, D], action [*B, A]) -> Q [*B, 1]`` with frozen normalisation."""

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


class RawOutputs(nn.Module):
    """The MLP outputs of an :class:`OracleNet` (its head skipped): SAC's ``[loc, scale]``."""

    def __init__(self, net: OracleNet):
        super().__init__()
        self.net = net

    def forward(self, obs):
        return self.net.raw(obs)


def make_offpolicy(algorithm, spec, env, warm, loc, scale, hp) -> Learner:
    """SAC (``SACLoss``, tanh-normal policy) or TD3 (``TD3Loss``), continuous actions.

    The oracle is SAC's median action or TD3's deterministic actor. The warm-up frames count towards
    ``total_frames``; target nets follow by soft updates at rate ``tau``; TD3 explores with Gaussian
    noise of std ``exploration_sigma``.
    """
    action_spec = env.full_action_spec_unbatched[env.action_key]
    low = torch.as_tensor(spec.action_low, dtype=torch.float32)
    high = torch.as_tensor(spec.action_high, dtype=torch.float32)
    n_act, obs_dim, hidden = len(spec.action_low), spec.observation_dim, hp["hidden"]

    def critic():  # built after the actor: the order of the random initialisations is part of a seed
        return ValueOperator(QNet(obs_dim, n_act, hidden, loc, scale, (high - low) / 2),
                             in_keys=["observation", "action"])

    if algorithm == "sac":
        net = OracleNet(obs_dim, 2 * n_act, hidden, head="tanh_mean", action_low=low, action_high=high,
                        obs_loc=loc, obs_scale=scale)
        actor = ProbabilisticActor(
            TensorDictModule(nn.Sequential(RawOutputs(net), NormalParamExtractor()),
                             in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
            distribution_kwargs={"low": low, "high": high}, return_log_prob=False,
        )
        loss = SACLoss(actor, critic(), num_qvalue_nets=2, loss_function="l2", alpha_init=hp["alpha_init"],
                       action_spec=action_spec)
        policy = actor
    else:
        net = OracleNet(obs_dim, n_act, hidden, head="tanh", action_low=low, action_high=high,
                        obs_loc=loc, obs_scale=scale)
        actor = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
        loss = TD3Loss(actor, critic(), action_spec=action_spec, num_qvalue_nets=2,
                       policy_noise=hp["policy_noise"], noise_clip=hp["noise_clip"], loss_function="l2")
        noise = AdditiveGaussianModule(action_spec, sigma_init=hp["exploration_sigma"],
                                       sigma_end=hp["exploration_sigma"], annealing_num_steps=1)
        policy = TensorDictSequential(actor, noise)
    loss.make_value_estimator(gamma=hp["gamma"])
    updater = SoftUpdate(loss, tau=hp["tau"])
    optimizers = {
        "actor": torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), lr=hp["lr_actor"]),
        "critic": torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()),
                                   lr=hp["lr_critic"]),
    }
    if algorithm == "sac":
        optimizers["alpha"] = torch.optim.Adam([loss.log_alpha], lr=hp["lr_critic"])
    return Learner(net, policy, loss, optimizers, hp["frames_per_batch"], warm.numel(), hp["total_frames"],
                   buffer=make_replay_buffer(warm, hp), target_updater=updater)


# --- evaluation, checkpoints, benchmark, zoo ----------------------------------------------------

def eval_returns(actor, env: str, episodes: int, seed: int) -> torch.Tensor:
    """Returns ``float64 [episodes]`` of full gymnasium episodes with the true reward."""
    result = evaluate(actor, env, episodes=episodes, seed=seed, backend="gym",
                      record_observations=False, progress=False)
    return result.returns[0]


class CheckpointKeeper:
    """Evaluate the deterministic oracle now and then; checkpoint it whenever it beats the best.

    Args:
        net: the :class:`OracleNet` being trained (it *is* the oracle).
        env / algorithm: stored in the checkpoint.
        path: where the best checkpoint goes (atomic writes); ``None``: nothing on disk.
        episodes: gymnasium episodes per evaluation (true reward).
        seed: the run's seed; evaluation ``k`` uses ``EVAL_SEED_OFFSET + 1000 * seed + episodes * k``.
        stop_return: :meth:`evaluate` says stop once a mean reaches it (``None``: never).
        logger: optional ``torchrl.record.loggers`` logger.
        config: plain-value training config stored in the metadata.
    """

    def __init__(self, net, env, algorithm, path, *, episodes, seed, stop_return=None, logger=None,
                 config=None):
        self.net, self.env, self.algorithm = net, get_spec(env).name, algorithm
        self.path = None if path is None else Path(path)
        self.episodes, self.seed, self.stop_return = int(episodes), int(seed), stop_return
        self.logger, self.config = logger, dict(config or {})
        self.best, self.best_path = -math.inf, None
        self.history: list[tuple[int, float]] = []
        self.start = time.perf_counter()

    def evaluate(self, frames: int) -> bool:
        """Evaluate after ``frames`` env frames; return ``True`` when training should stop."""
        seed = EVAL_SEED_OFFSET + 1000 * self.seed + self.episodes * len(self.history)
        self.net.eval()
        returns = eval_returns(oracle_actor(self.net, self.env), self.env, self.episodes, seed)
        self.net.train()
        mean, std = float(returns.mean()), float(returns.std()) if len(returns) > 1 else 0.0
        self.history.append((int(frames), mean))
        if self.logger is not None:
            self.logger.log_scalar("eval/return_mean", mean, step=int(frames))
            self.logger.log_scalar("eval/return_std", std, step=int(frames))
        log.info("%s %s: %d frames, eval return %.1f ± %.1f (best %.1f)",
                 self.env, self.algorithm, frames, mean, std, self.best)
        if mean > self.best:
            self.best = mean
            if self.path is not None:
                meta = {"frames": int(frames), "wall_time_s": float(time.perf_counter() - self.start),
                        "eval_return_mean": mean, "eval_return_std": std, "eval_episodes": self.episodes,
                        "eval_seed": seed, "num_parameters": num_parameters(self.net),
                        "torch_version": torch.__version__, "config": self.config}
                self.best_path = save_checkpoint(self.path, self.net, env=self.env,
                                                 algorithm=self.algorithm, metadata=meta)
        return self.reached_stop

    @property
    def reached_stop(self) -> bool:
        """``True`` once the last evaluation's mean reached ``stop_return``."""
        return self.stop_return is not None and bool(self.history) and self.history[-1][1] >= self.stop_return

    def state_dict(self) -> dict:
        """``best``, ``best_path`` (a string or ``None``) and ``history`` (``[frames, mean]`` pairs)."""
        return {"best": float(self.best), "best_path": None if self.best_path is None else str(self.best_path),
                "history": [[int(f), float(m)] for f, m in self.history]}

    def load_state_dict(self, state: dict) -> None:
        """Go on from :meth:`state_dict`: the next evaluation uses the next seeds, beats the same best.

        When the best checkpoint file has gone meanwhile, the next evaluation writes a new one.
        """
        self.best = float(state["best"])
        self.best_path = None if state["best_path"] is None else Path(state["best_path"])
        self.history = [(int(f), float(m)) for f, m in state["history"]]
        if self.best_path is not None and not self.best_path.is_file():
            log.warning("the best checkpoint %s (eval return %.1f) is gone; the next evaluation writes a "
                        "new one", self.best_path, self.best)
            self.best, self.best_path = -math.inf, None


def benchmark_checkpoint(path, *, episodes: int = 100, seed: int = BENCHMARK_SEED,
                         wall_time_s: float | None = None) -> dict:
    """Evaluate a checkpoint on ``episodes`` unseen-seed episodes and store the figures in it.

    Writes ``benchmark_return_mean/std``, ``benchmark_episodes``, ``benchmark_seed`` (and, if given,
    ``wall_time_s`` = the whole training run, keeping the time to the best checkpoint as
    ``wall_time_to_best_s``) into the checkpoint's metadata. Returns the metadata.
    """
    ckpt, actor = load_checkpoint(path), load_oracle(path)
    returns = eval_returns(actor, ckpt["env"], episodes, seed)
    meta = dict(ckpt["metadata"])
    meta.update(benchmark_return_mean=float(returns.mean()), benchmark_return_std=float(returns.std()),
                benchmark_episodes=int(episodes), benchmark_seed=int(seed))
    if wall_time_s is not None:  # the whole run's wall time; the keeper recorded the time to the best
        meta.setdefault("wall_time_to_best_s", meta.get("wall_time_s"))
        meta["wall_time_s"] = float(wall_time_s)
    save_checkpoint(path, actor.module[0], env=ckpt["env"], algorithm=ckpt["algorithm"], metadata=meta)
    return meta


def ship_checkpoint(path, *, force: bool = False) -> Path:
    """Copy a benchmarked checkpoint into the package zoo if it meets ``MIN_RETURNS``.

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


# --- training state: resume an interrupted run ------------------------------------------------

STATE_FORMAT = "torchrl_trees.training_state"
STATE_VERSION = 1
# What a resumed run may set differently from the interrupted one: the budget (a finished run can be
# extended). Every other entry of the state's config must match (env, algorithm, seed, backend and the
# hyperparameters).
RESUME_MAY_CHANGE = ("total_frames", "stop_return")
_STATE_ENTRIES = ("config", "progress", "keeper", "learner", "obs_loc", "obs_scale", "wall_time_s", "rng")
_RUN_KEYS = {"env": "env", "algorithm": "oracle", "seed": "seed", "backend": "backend"}


def training_state_path(out: str | Path) -> Path:
    """Where the training state of the run whose best checkpoint is ``out`` goes: ``<out>.state.pt``.

    >>> training_state_path("runs/oracles/pendulum_td3_s0.pt").name
    'pendulum_td3_s0.state.pt'
    """
    return Path(out).with_suffix(".state.pt")


def max_state_bytes(spec, hp: dict) -> int:
    """An upper bound of the training-state file this config writes (checked before torch reads one).

    The replay capacity at 8 bytes per stored number, 16 copies of the widest network this config
    builds (actor, critics, targets, two Adam moments each) at 4 bytes, and 16 MiB for the rest.
    """
    obs, act = spec.observation_dim, spec.action_dim
    widths = [obs + act, *hp["hidden"], 2 * max(act, spec.n_actions)]
    net = sum(a * b + b for a, b in pairwise(widths))
    replay = int(hp.get("buffer_size", 0)) * (2 * obs + act + 3) * 8
    return 16 * MiB + 16 * 4 * net + replay


@dataclass
class Progress:
    """The training loop's counters.

    Attributes:
        frames: env frames counted (warm-up frames included for the off-policy algorithms).
        next_eval: frames at which the next evaluation is due.
        batches: collector batches consumed (PPO anneals its learning rate by it).
        update_credit: gradient steps owed to the frames collected so far (``utd`` per frame).
        n_updates: gradient steps taken.
    """

    frames: int
    next_eval: int
    batches: int = 0
    update_credit: float = 0.0
    n_updates: int = 0


def _plain_config(config: dict) -> dict:
    """``config`` with tuples as lists: as a state file stores it, comparable with ``==``."""
    return {str(k): list(v) if isinstance(v, tuple) else v for k, v in config.items()}


@dataclass
class TrainingState:
    """Everything an interrupted training run needs to go on where it stopped (``resume=true``).

    The file (``torch.save`` of a dict of tensors and plain values, written atomically, read back with
    ``weights_only=True``) holds ``format``/``version`` and:

    - ``config``: env, algorithm, seed, backend and the hyperparameters; a resumed run must match it
      but for :data:`RESUME_MAY_CHANGE`;
    - ``progress``: the loop's counters (:class:`Progress`);
    - ``keeper``: the :class:`CheckpointKeeper`'s ``best``, ``best_path`` and ``history``;
    - ``learner``: :meth:`Learner.state_dict` (networks, targets, ``log_alpha``, optimisers, the
      exploration annealing, the replay buffer's rows and cursor);
    - ``obs_loc``, ``obs_scale``: the frozen observation normalisation (also inside the networks);
    - ``wall_time_s``: training time so far; ``rng``: torch's global RNG state.

    What it does not hold: the training envs' episodes. A resumed run starts fresh episodes (the env
    re-seeded from the run's seed), so it does not repeat the uninterrupted run's frames exactly.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "run.state.pt"
        >>> TrainingState.load(path, {})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileNotFoundError: no training state at ...
    """

    config: dict
    progress: Progress
    keeper: dict
    learner: dict
    obs_loc: torch.Tensor
    obs_scale: torch.Tensor
    wall_time_s: float
    rng: torch.Tensor

    @classmethod
    def capture(cls, config: dict, progress: Progress, learner: Learner, keeper: CheckpointKeeper,
                loc: torch.Tensor, scale: torch.Tensor, *, wall_time_s: float) -> TrainingState:
        """The state of a run now, to :meth:`save` at once (the networks' tensors are the live ones)."""
        return cls(_plain_config(config), replace(progress), keeper.state_dict(), learner.state_dict(),
                   loc.clone(), scale.clone(), float(wall_time_s), torch.get_rng_state())

    def save(self, path: str | Path) -> Path:
        """Write the state to ``path`` atomically: a run killed while writing leaves the previous one."""
        payload = {"format": STATE_FORMAT, "version": STATE_VERSION, "config": self.config,
                   "progress": vars(self.progress), "keeper": self.keeper, "learner": self.learner,
                   "obs_loc": self.obs_loc, "obs_scale": self.obs_scale, "wall_time_s": self.wall_time_s,
                   "rng": self.rng}
        return atomic_write(path, lambda f: torch.save(payload, f))

    @classmethod
    def load(cls, path: str | Path, config: dict, *, max_bytes: int = 256 * MiB) -> TrainingState:
        """Read a state file (bounded by ``max_bytes``, ``weights_only=True``) written for ``config``.

        Raises ``FileNotFoundError`` when there is none, ``ValueError`` when the file is unreadable
        (truncated, not a state file) or was written for another env, algorithm, seed, backend or
        hyperparameter than ``config`` has (the message names the entry and how to resume).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no training state at {str(path)!r}")
        try:
            raw = safe_torch_load(path, max_bytes=max_bytes, what="training state")
        except ValueError as err:  # a truncated write, another file, a file over the bound
            raise type(err)(f"{err}; delete it or start afresh with resume=false") from err
        if not isinstance(raw, dict) or raw.get("format") != STATE_FORMAT:
            raise ValueError(f"{str(path)!r} is a torch file but not a training state of "
                             f"examples/train_oracle.py (expected a dict with format={STATE_FORMAT!r})")
        if raw.get("version") != STATE_VERSION:
            raise ValueError(f"{str(path)!r} has training-state version {raw.get('version')}, expected "
                             f"{STATE_VERSION}; start afresh with resume=false")
        missing = [k for k in _STATE_ENTRIES if k not in raw]
        if missing:
            raise ValueError(f"{str(path)!r} lacks the training-state entries {missing}")
        _check_same_run(path, raw["config"], _plain_config(config))
        try:
            progress = Progress(**raw["progress"])
        except TypeError as err:
            raise ValueError(f"{str(path)!r}: its progress entry is not the training loop's counters: "
                             f"{err}") from err
        return cls(raw["config"], progress, raw["keeper"], raw["learner"], raw["obs_loc"], raw["obs_scale"],
                   float(raw["wall_time_s"]), raw["rng"])

    def restore(self, learner: Learner, keeper: CheckpointKeeper, path: str | Path = "the state") -> Progress:
        """Load the networks, optimisers, replay and keeper back; return the loop's counters.

        The RNG is not set here: the script sets it right before collecting (:attr:`rng`).
        """
        try:
            learner.load_state_dict(self.learner)
            keeper.load_state_dict(self.keeper)
        except (KeyError, TypeError, RuntimeError, ValueError) as err:
            raise ValueError(f"{str(path)!r} does not fit the learner this config builds "
                             f"({type(err).__name__}: {str(err).strip()[:300]}); start afresh with "
                             "resume=false") from err
        keeper.start = time.perf_counter() - self.wall_time_s
        return replace(self.progress)


def _check_same_run(path: Path, saved: dict, current: dict) -> None:
    """Refuse a state whose run differs from ``current`` in anything but :data:`RESUME_MAY_CHANGE`."""
    if not isinstance(saved, dict):
        raise ValueError(f"{str(path)!r}: its config entry is not a mapping")
    for key in sorted(set(saved) | set(current), key=lambda k: (k not in _RUN_KEYS, k)):
        if key in RESUME_MAY_CHANGE or saved.get(key) == current.get(key):
            continue
        option = _RUN_KEYS.get(key) or (f"env.train.{key}" if key in TRAIN_DEFAULTS else f"oracle.{key}")
        raise ValueError(
            f"{str(path)!r} is the training state of another run: {key}={saved.get(key)!r} there, "
            f"{current.get(key)!r} now. Resume it with {option}={_override(saved.get(key))}, or start "
            f"afresh with resume=false (or another out=)")


def _override(value) -> str:
    """``value`` as a Hydra command-line value (``null``, ``true``, ``[64,64]``, ``pendulum``)."""
    if value is None or isinstance(value, bool):
        return {None: "null", True: "true", False: "false"}[value]
    if isinstance(value, list):
        return f"[{','.join(_override(v) for v in value)}]"
    return str(value)
