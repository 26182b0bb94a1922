"""Train an oracle with TorchRL, benchmark it on 100 unseen episodes, optionally ship it to the zoo.

    python examples/train_oracle.py env=pendulum                  # the env's default algorithm
    python examples/train_oracle.py env=cartpole oracle=dqn seed=1
    python examples/train_oracle.py env=cartpole env.train.total_frames=20000 oracle.lr=1e-3
    python examples/train_oracle.py env=pendulum ship=true        # copy to torchrl_trees/oracles/zoo/

Every option is documented in torchrl_trees/conf/: train_oracle.yaml, oracle/<algo>.yaml and
env/<env>.yaml (``--cfg job`` prints the composed config).

One loop serves PPO, DQN, TD3 and SAC: random warm-up frames (the frozen observation normalisation,
and the first replay data), a collector, one update per batch, and an evaluation every
``eval_interval`` frames that checkpoints the best deterministic oracle. The builders are in
train_oracle_utils.py, the training-only reward shaping in train_oracle_shaping.py.

Resuming (long MuJoCo runs get killed): every ``state_interval`` frames, and when training ends,
the whole training state (networks, targets, optimisers, replay buffer, counters, the keeper's best
and history, exploration annealing, normalisation, torch's RNG) is written atomically to
``<out>.state.pt``; ``resume=true`` goes on from it (or starts afresh, saying so, when there is none)
and refuses a state of another env, algorithm, seed, backend or hyperparameter. ``total_frames`` and
``stop_return`` may change, so a finished run can be extended. The training envs start fresh
episodes on resume (re-seeded from ``seed``): a resumed run continues the learner exactly, not the
uninterrupted run's frames.

    python examples/train_oracle.py env=hopper resume=true       # after an interruption
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig
from torchrl.collectors import Collector
from tqdm.auto import tqdm
from train_oracle_shaping import shape_reward
from train_oracle_utils import (
    REPLAY_KEYS,
    CheckpointKeeper,
    Progress,
    TrainingState,
    benchmark_checkpoint,
    hyperparameters,
    make_learner,
    make_logger,
    make_train_env,
    max_state_bytes,
    observation_stats,
    ship_checkpoint,
    training_state_path,
    warm_up,
)

from torchrl_trees.envs import get_spec
from torchrl_trees.experiment import CONF_DIR
from torchrl_trees.oracles import MIN_RETURNS

log = logging.getLogger("train_oracle")


def ppo_update(learner, data, hp: dict, batch: int) -> dict:
    """PPO on one collected batch ``[num_envs, T]``: ``epochs`` passes of ``minibatches`` steps."""
    (optimizer,) = learner.optimizers.values()
    if hp["anneal_lr"]:
        n_batches = learner.total_frames // learner.frames_per_batch
        for group in optimizer.param_groups:
            group["lr"] = hp["lr"] * (1 - batch / n_batches)
    size = learner.frames_per_batch // hp["minibatches"]
    for _ in range(hp["epochs"]):
        with torch.no_grad():
            learner.advantage(data)  # recomputed each epoch, with the current value net
        flat = data.reshape(-1)
        perm = torch.randperm(flat.numel())
        for j in range(hp["minibatches"]):
            out = learner.loss(flat[perm[j * size:(j + 1) * size]])
            loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(learner.loss.parameters(), hp["grad_clip"])
            optimizer.step()
    return {"loss": loss.item()}


def dqn_step(learner, sample, hp: dict, step: int) -> dict:
    (optimizer,) = learner.optimizers.values()
    loss = learner.loss(sample)["loss"]
    optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(learner.loss.parameters(), hp["grad_clip"])
    optimizer.step()
    return {"loss": loss.item()}


def sac_step(learner, sample, hp: dict, step: int) -> dict:
    out = learner.loss(sample)
    loss = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    for optimizer in learner.optimizers.values():
        optimizer.zero_grad()
    loss.backward()
    for optimizer in learner.optimizers.values():
        optimizer.step()
    return {"loss_actor": out["loss_actor"].item(), "loss_qvalue": out["loss_qvalue"].item()}


def td3_step(learner, sample, hp: dict, step: int) -> dict:
    opt = learner.optimizers
    q_loss, _ = learner.loss.value_loss(sample)
    opt["critic"].zero_grad()
    q_loss.backward()
    opt["critic"].step()
    if step % hp["policy_delay"] == 0:  # the actor (and, through SoftUpdate, the targets) lag
        a_loss, _ = learner.loss.actor_loss(sample)
        opt["actor"].zero_grad()
        a_loss.backward()
        opt["actor"].step()
    return {"loss_qvalue": q_loss.item()}


GRADIENT_STEPS = {"dqn": dqn_step, "sac": sac_step, "td3": td3_step}


def train(env, learner, keeper, run: Progress, hp: dict, *, algo: str, logger, bar, save_state,
          state_interval: int, rng=None) -> None:
    """Collect from ``env`` and learn, from ``run.frames`` on, until ``total_frames`` or ``stop_return``.

    ``run`` is updated in place; ``save_state()`` is called every ``state_interval`` frames (0: never)
    and when training ends. ``rng`` (a resumed run's torch RNG state) is set once the collector is
    built, right before collecting: the random stream goes on where the interrupted run left it.
    """
    total = learner.total_frames
    collector = Collector(env, learner.policy, frames_per_batch=learner.frames_per_batch,
                          auto_register_policy_transforms=False,
                          total_frames=max(total - run.frames, learner.frames_per_batch))
    next_state = (run.frames // state_interval + 1) * state_interval if state_interval else None
    if rng is not None:
        torch.set_rng_state(rng)
    for data in collector:
        run.frames += data.numel()
        bar.update(data.numel())
        shape_reward(data, hp["shaping"], hp["gamma"], hp["shaping_scale"])
        metrics = {"train/reward_mean": float(data["next", "reward"].mean())}
        if algo == "ppo":
            metrics.update(ppo_update(learner, data, hp, run.batches))
        else:  # off-policy: into the replay buffer, then `utd` gradient steps per collected frame
            data = data.reshape(-1)
            if learner.exploration is not None:
                learner.exploration.step(data.numel())
            learner.buffer.extend(data.select(*REPLAY_KEYS))
            run.update_credit += hp["utd"] * data.numel()
            while run.update_credit >= 1:
                run.update_credit -= 1
                run.n_updates += 1
                metrics.update(GRADIENT_STEPS[algo](learner, learner.buffer.sample(), hp, run.n_updates))
                learner.target_updater.step()
        run.batches += 1
        collector.update_policy_weights_()
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key if "/" in key else f"train/{key}", value, step=run.frames)
        stop = False
        if run.frames >= run.next_eval or run.frames >= total:
            run.next_eval = (run.frames // hp["eval_interval"] + 1) * hp["eval_interval"]  # on the grid
            stop = keeper.evaluate(run.frames)
            bar.set_postfix(best=f"{keeper.best:.1f}")
        done = stop or run.frames >= total
        if next_state is not None and (run.frames >= next_state or done):
            save_state()
            next_state = (run.frames // state_interval + 1) * state_interval
        if done:
            break
    collector.shutdown()


@hydra.main(config_path=str(CONF_DIR), config_name="train_oracle", version_base=None)
def main(cfg: DictConfig) -> float:
    """Train (or, with ``resume=true``, go on training), benchmark and (``ship=true``) ship one oracle.

    Returns the benchmark mean (the best evaluation return when the benchmark is skipped).
    """
    torch.set_num_threads(int(cfg.num_threads))
    spec, algo, seed = get_spec(cfg.env.name), cfg.oracle.algorithm, int(cfg.seed)
    hp = hyperparameters(cfg)
    out = Path(to_absolute_path(cfg.out or f"runs/oracles/{spec.name}_{algo}_s{seed}.pt"))
    config = {"algorithm": algo, "env": spec.name, "seed": seed, **hp}
    state_config, state_file = {**config, "backend": cfg.backend}, training_state_path(out)
    state = None
    if cfg.resume and state_file.exists():
        state = TrainingState.load(state_file, state_config, max_bytes=max_state_bytes(spec, hp))
    elif cfg.resume:
        log.info("resume=true, but there is no training state %s: starting afresh", state_file)
    elif state_file.exists() and cfg.state_interval:
        log.info("starting afresh (resume=false): the training state %s will be overwritten", state_file)
    logger = make_logger(cfg.logger.backend, f"{spec.name}_{algo}_s{seed}_{time.strftime('%Y%m%d-%H%M%S')}",
                         to_absolute_path(cfg.log_dir))
    log.info("training %s on %s: %s", algo, spec.name, hp)
    start = time.perf_counter()

    # Random warm-up frames give the frozen observation normalisation (and the first replay data);
    # a resumed run takes the same steps, then loads its state over what they built.
    torch.manual_seed(seed)
    train_env = make_train_env(spec.name, hp["num_envs"], seed, cfg.backend)
    warm = warm_up(train_env, hp["init_random_frames"])
    loc, scale = observation_stats(warm["observation"], enabled=hp["obs_norm"])
    shape_reward(warm, hp["shaping"], hp["gamma"], hp["shaping_scale"])
    learner = make_learner(algo, spec, train_env, warm, loc, scale, hp)

    keeper = CheckpointKeeper(learner.net, spec.name, algo, out, episodes=hp["eval_episodes"], seed=seed,
                              stop_return=hp["stop_return"], logger=logger, config=config)
    run = Progress(frames=learner.start_frames, next_eval=hp["eval_interval"])
    if state is not None:
        run = state.restore(learner, keeper, state_file)
        if not (torch.equal(loc, state.obs_loc) and torch.equal(scale, state.obs_scale)):
            log.warning("the warm-up frames gave another observation normalisation than the interrupted "
                        "run's (another env version?); the saved one is kept")
        loc, scale, start = state.obs_loc, state.obs_scale, start - state.wall_time_s
        log.info("resumed %s: %d frames, %d updates, best eval return %.1f", state_file, run.frames,
                 run.n_updates, keeper.best)

    def save_state():
        TrainingState.capture(state_config, run, learner, keeper, loc, scale,
                              wall_time_s=time.perf_counter() - start).save(state_file)
        log.info("training state after %d frames: %s", run.frames, state_file)

    total = learner.total_frames
    bar = tqdm(total=total, initial=run.frames, disable=not cfg.progress, desc=f"{spec.name} {algo}")
    if run.frames < total and not keeper.reached_stop:
        train(train_env, learner, keeper, run, hp, algo=algo, logger=logger, bar=bar, save_state=save_state,
              state_interval=int(cfg.state_interval), rng=None if state is None else state.rng)
    else:
        log.info("%s has nothing left to train (%d of %d frames%s)", state_file, run.frames, total,
                 ", stop_return reached" if keeper.reached_stop else "")
    bar.close()
    wall = time.perf_counter() - start
    log.info("best eval return %.1f after %d frames, %.0f s; checkpoint %s",
             keeper.best, run.frames, wall, keeper.best_path)

    # The final benchmark: fresh seeds, never used in training or in the evaluations above.
    if keeper.best_path is None or not cfg.benchmark_episodes:
        return keeper.best
    meta = benchmark_checkpoint(keeper.best_path, episodes=int(cfg.benchmark_episodes), wall_time_s=wall)
    mean, std, minimum = meta["benchmark_return_mean"], meta["benchmark_return_std"], MIN_RETURNS[spec.name]
    log.info("benchmark over %d unseen episodes: %.1f ± %.1f (minimum %.1f: %s)",
             cfg.benchmark_episodes, mean, std, minimum, "PASS" if mean >= minimum else "FAIL")
    if cfg.ship:
        if mean >= minimum:
            log.info("shipped to %s", ship_checkpoint(keeper.best_path))
        else:
            log.warning("not shipped: below the minimum")
    return mean


if __name__ == "__main__":
    main()
