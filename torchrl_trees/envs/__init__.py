"""Environments: the registry of the paper's seven tasks, CartPole-SwingUp, and ``make_env``."""

import gymnasium as gym

from torchrl_trees.envs.factory import BACKENDS, make_env
from torchrl_trees.envs.registry import ENVS, EnvSpec, get_spec
from torchrl_trees.envs.swingup import CartPoleSwingUpEnv

if "CartPoleSwingUp-v1" not in gym.registry:
    gym.register(
        id="CartPoleSwingUp-v1",
        entry_point="torchrl_trees.envs.swingup:CartPoleSwingUpEnv",
        max_episode_steps=1000,
        reward_threshold=840.0,
    )

__all__ = ["BACKENDS", "ENVS", "CartPoleSwingUpEnv", "EnvSpec", "get_spec", "make_env"]
