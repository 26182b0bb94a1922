"""Make the Stable-Baselines3 fixtures of ``tests/oracles/test_sb3.py`` (run with SB3 installed).

The test suite checks :func:`torchrl_trees.oracles.sb3.from_sb3` against SB3's *own* deterministic
actions without installing SB3. This script, run once in a scratch environment that has SB3, writes
what the tests compare against:

- ``<name>.zip``: tiny SB3 2.x checkpoints with a Box action space or non-default architecture,
  trained for a few thousand steps (TD3, SAC, SAC with gSDE, PPO with Box actions, A2C discrete);
- ``ppo_norm_pendulum.zip`` trained inside ``VecNormalize``, its statistics as SB3 saves them
  (``ppo_norm_pendulum/vec_normalize.pkl``, ``VecNormalize.save``) and ``ppo_norm_pendulum.npz``:
  SB3's actions for raw observations (``predict(venv.normalize_obs(obs))``) and ``obs_rms``;
- ``<name>.npz`` beside each zip, and ``cp_ppo.npz`` / ``mc_dqn.npz`` / ``ab_dqn.npz`` for the
  paper's SB3 1.x checkpoints: SB3's ``predict(obs, deterministic=True)`` on a fixed set of
  observations, plus the box the observations were drawn from and the mean return of SB3's own
  evaluation (``evaluate_policy``, 100 episodes) for the paper checkpoints.

The observations are a Halton sequence scaled to a box (pure float64 arithmetic, so the test can
rebuild them bit for bit without storing them); the first rows are stored as a checksum.

Usage (never install SB3 into the project's venv)::

    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install torch==2.13.0 stable-baselines3
    /tmp/sb3venv/bin/python scripts/make_sb3_fixture.py --out tests/data \
        --paper-dir DIR_WITH_THE_PAPERS_SB3_ZIPS   # cp_ppo.zip, mc_dqn.zip, ab_dqn.zip
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import os
import tempfile
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3
from stable_baselines3.common.evaluation import evaluate_policy

log = logging.getLogger("make_sb3_fixture")

N_SMALL = 1000  # observations recorded for the tiny fixtures
N_PAPER = 10_000  # observations recorded for the paper checkpoints
N_CHECK = 5  # leading observations stored as a checksum of the Halton sequence

PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29)


def halton(n: int, d: int) -> np.ndarray:
    """First ``n`` points (from index 1) of the ``d``-dimensional Halton sequence, float64 [n, d]."""
    out = np.empty((n, d))
    for j in range(d):
        base = PRIMES[j]
        i = np.arange(1, n + 1, dtype=np.int64)
        f, r = 1.0, np.zeros(n)
        while (i > 0).any():
            f /= base
            r += f * (i % base)
            i //= base
        out[:, j] = r
    return out


def box_observations(low, high, n: int) -> np.ndarray:
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    return (low + (high - low) * halton(n, low.size)).astype(np.float32)


def save_npz(path: Path, **arrays) -> None:
    """Write ``arrays`` to ``path`` atomically."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    with os.fdopen(fd, "wb") as f:
        np.savez_compressed(f, **arrays)
    os.replace(tmp, path)


def save_model(model, path: Path) -> None:
    """Save an SB3 model to ``path`` atomically, without the replay buffer."""
    buf = io.BytesIO()
    model.save(buf)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".zip.tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(buf.getvalue())
    os.replace(tmp, path)
    with zipfile.ZipFile(path) as z:  # fail here, not in the tests, if SB3 changed its format
        json.loads(z.read("data"))


def record(model, low, high, n: int, path: Path, **extra) -> None:
    obs = box_observations(low, high, n)
    actions, _ = model.predict(obs, deterministic=True)
    save_npz(path, low=np.asarray(low, np.float64), high=np.asarray(high, np.float64),
             obs_head=obs[:N_CHECK], actions=np.asarray(actions), **extra)
    log.info(f"wrote {path} ({n} observations, actions {np.asarray(actions).shape})")


PENDULUM_BOX = ([-1.0, -1.0, -8.0], [1.0, 1.0, 8.0])
CARTPOLE_BOX = ([-4.8, -3.0, -0.42, -3.5], [4.8, 3.0, 0.42, 3.5])


def tiny_fixtures(out: Path, steps: int) -> None:
    """Train and record the tiny SB3 2.x fixtures."""
    specs = [
        # name, algorithm, env id, constructor kwargs, training steps, observation box
        ("td3_pendulum", TD3, "Pendulum-v1",
         dict(policy_kwargs=dict(net_arch=[32, 32]), learning_starts=500), steps, PENDULUM_BOX),
        ("sac_pendulum", SAC, "Pendulum-v1",
         dict(policy_kwargs=dict(net_arch=[32, 32]), learning_starts=500), steps, PENDULUM_BOX),
        ("sac_sde_pendulum", SAC, "Pendulum-v1",
         dict(policy_kwargs=dict(net_arch=[16, 16]), use_sde=True, learning_starts=200),
         steps // 3, PENDULUM_BOX),
        ("ppo_pendulum", PPO, "Pendulum-v1",
         dict(policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[8]), activation_fn=torch.nn.ReLU),
              n_steps=256, batch_size=64), steps, PENDULUM_BOX),
        ("a2c_cartpole", A2C, "CartPole-v1",
         dict(policy_kwargs=dict(net_arch=[16], activation_fn=torch.nn.ELU)), steps, CARTPOLE_BOX),
    ]
    for name, algo, env_id, kwargs, n_steps, (low, high) in specs:
        model = algo("MlpPolicy", gym.make(env_id), seed=0, device="cpu", **kwargs)
        model.learn(n_steps)
        save_model(model, out / f"{name}.zip")
        reloaded = algo.load(out / f"{name}.zip", device="cpu")
        record(reloaded, low, high, N_SMALL, out / f"{name}.npz")


def vecnormalize_fixture(out: Path, steps: int) -> None:
    """A PPO agent trained inside ``VecNormalize``: zip, SB3's pickle of the statistics, actions."""
    from stable_baselines3.common.vec_env import VecNormalize

    name = "ppo_norm_pendulum"
    venv = VecNormalize(_sb3_vec("Pendulum-v1", n_envs=2), clip_obs=5.0)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", n_steps=256, batch_size=64,
                policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[8])))
    model.learn(steps)
    save_model(model, out / f"{name}.zip")
    (out / name).mkdir(exist_ok=True)
    venv.save(out / name / "vec_normalize.pkl")
    stats = VecNormalize.load(out / name / "vec_normalize.pkl", _sb3_vec("Pendulum-v1"))
    obs = box_observations(*PENDULUM_BOX, N_SMALL)
    actions, _ = PPO.load(out / f"{name}.zip", device="cpu").predict(stats.normalize_obs(obs), deterministic=True)
    low, high = PENDULUM_BOX
    save_npz(out / f"{name}.npz", low=np.asarray(low, np.float64), high=np.asarray(high, np.float64),
             obs_head=obs[:N_CHECK], actions=np.asarray(actions), mean=stats.obs_rms.mean,
             var=stats.obs_rms.var, clip_obs=np.float64(stats.clip_obs), epsilon=np.float64(stats.epsilon))
    log.info(f"wrote {out / name}.zip, .npz and {name}/vec_normalize.pkl")


PAPER = [
    # name, algorithm, env id, observation box (beyond the visited region on every side)
    ("cp_ppo", PPO, "CartPole-v1", CARTPOLE_BOX),
    ("mc_dqn", DQN, "MountainCar-v0", ([-1.2, -0.07], [0.6, 0.07])),
    ("ab_dqn", DQN, "Acrobot-v1",
     ([-1.0, -1.0, -1.0, -1.0, -4 * np.pi, -9 * np.pi], [1.0, 1.0, 1.0, 1.0, 4 * np.pi, 9 * np.pi])),
]


def paper_fixtures(out: Path, paper_dir: Path, episodes: int) -> None:
    """Record SB3's actions and returns of the paper's SB3 1.x checkpoints (loaded by SB3 2.x)."""
    for name, algo, env_id, (low, high) in PAPER:
        env = gym.make(env_id)
        # SB3 1.x pickled schedules and gym (not gymnasium) spaces: replace them on load.
        custom = {"lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.2,
                  "exploration_schedule": lambda _: 0.0,
                  "observation_space": env.observation_space, "action_space": env.action_space}
        model = algo.load(paper_dir / f"{name}.zip", custom_objects=custom, device="cpu")
        rewards, _ = evaluate_policy(model, _sb3_vec(env_id), n_eval_episodes=episodes,
                                     deterministic=True, return_episode_rewards=True)
        mean = float(np.mean(rewards))
        log.info(f"{name}: SB3 evaluate_policy mean return over {episodes} episodes = {mean:.2f}")
        record(model, low, high, N_PAPER, out / f"{name}.npz",
               sb3_mean_return=np.float64(mean), sb3_episodes=np.int64(episodes))


def _sb3_vec(env_id: str, n_envs: int = 1):
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(env_id, n_envs=n_envs, seed=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("tests/data"))
    parser.add_argument("--paper-dir", type=Path,
                        help="folder with the paper's SB3 checkpoints (cp_ppo.zip, mc_dqn.zip, ab_dqn.zip)")
    parser.add_argument("--steps", type=int, default=3000, help="training steps per tiny fixture")
    parser.add_argument("--episodes", type=int, default=100, help="SB3 evaluation episodes")
    parser.add_argument("--skip-tiny", action="store_true")
    parser.add_argument("--skip-paper", action="store_true")
    parser.add_argument("--only-vecnormalize", action="store_true", help="only the VecNormalize fixture")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.only_vecnormalize:
        return vecnormalize_fixture(args.out, args.steps)
    if not args.skip_tiny:
        tiny_fixtures(args.out, args.steps)
    if not args.skip_paper:
        paper_fixtures(args.out, args.paper_dir, args.episodes)


if __name__ == "__main__":
    main()
