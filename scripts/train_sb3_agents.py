"""Train the Stable-Baselines3 agents that the "any environment, any agent" section of the README and
``tests/data/`` use: agents a user would bring, on envs that are not among the registry's seven.

Needs ``pip install stable-baselines3 "gymnasium[mujoco,box2d]"`` (not a dependency of torchrl-trees;
the library reads SB3 zips without SB3). Writes ``<out>/<name>.zip`` and, for the VecNormalize agent,
``<out>/<name>/vec_normalize.pkl`` under SB3's own documented name, as ``VecNormalize.save`` writes it.

    python scripts/train_sb3_agents.py --out /tmp/sb3_agents [--only ppo_lunarlandercontinuous] [--resume]

Hyperparameters follow RL Baselines3 Zoo's for these envs, with more parallel envs on InvertedDoublePendulum
so that a 2-core machine trains it in minutes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

AGENTS = {
    # name: (env id, n_envs, VecNormalize?, timesteps, PPO kwargs)
    "ppo_lunarlandercontinuous": ("LunarLanderContinuous-v3", 16, False, 1_000_000, dict(
        n_steps=1024, batch_size=64, gae_lambda=0.98, gamma=0.999, n_epochs=4, ent_coef=0.01)),
    "ppo_inverteddoublependulum": ("InvertedDoublePendulum-v5", 8, True, 1_000_000, dict(
        n_steps=256, batch_size=512, gamma=0.98, learning_rate=1.55e-4, ent_coef=1e-6, clip_range=0.4,
        n_epochs=10, gae_lambda=0.8, max_grad_norm=0.5, vf_coef=0.7,
        policy_kwargs=dict(net_arch=dict(pi=[256, 256], vf=[256, 256])))),
}


def train(name: str, out: Path, seed: int, resume: bool = False) -> None:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    env_id, n_envs, normalize, steps, kwargs = AGENTS[name]
    venv = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    if resume:  # train the saved agent (and its statistics) for another `steps`
        if normalize:
            venv = VecNormalize.load(out / name / "vec_normalize.pkl", venv)
        model = PPO.load(out / f"{name}.zip", env=venv, device="cpu")
    else:
        if normalize:
            venv = VecNormalize(venv, gamma=kwargs.get("gamma", 0.99))
        model = PPO("MlpPolicy", venv, seed=seed, verbose=1, device="cpu", **kwargs)
    model.learn(total_timesteps=steps, progress_bar=False, reset_num_timesteps=not resume)
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / f"{name}.zip")
    if normalize:
        (out / name).mkdir(exist_ok=True)
        venv.save(out / name / "vec_normalize.pkl")
        venv.training, venv.norm_reward = False, False
    mean, std = evaluate_policy(model, venv, n_eval_episodes=20, deterministic=True)
    print(f"{name}: {mean:.1f} +- {std:.1f} over 20 deterministic episodes")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--only", choices=sorted(AGENTS), action="append")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="train the agents in --out further")
    args = parser.parse_args()
    for name in args.only or AGENTS:
        train(name, args.out, args.seed, args.resume)


if __name__ == "__main__":
    main()
