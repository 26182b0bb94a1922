"""Environments: the registry of the paper's seven tasks, CartPole-SwingUp, the batched pure-torch
envs (:class:`BatchedEnv` subclasses, in ``TORCH_ENVS``) and ``make_env``."""

import gymnasium as gym

from torchrl_trees.envs.batched import BatchedEnv
from torchrl_trees.envs.classic_control import (
    AcrobotTorchEnv,
    CartPoleTorchEnv,
    MountainCarContinuousTorchEnv,
    MountainCarTorchEnv,
    PendulumTorchEnv,
)
from torchrl_trees.envs.factory import BACKENDS, TORCH_ENVS, make_env
from torchrl_trees.envs.registry import ENVS, EnvSpec, get_spec
from torchrl_trees.envs.swingup import CartPoleSwingUpEnv, CartPoleSwingUpTorchEnv

if "CartPoleSwingUp-v1" not in gym.registry:
    gym.register(
        id="CartPoleSwingUp-v1",
        entry_point="torchrl_trees.envs.swingup:CartPoleSwingUpEnv",
        max_episode_steps=1000,
        reward_threshold=840.0,
    )

__all__ = [
    "BACKENDS",
    "ENVS",
    "TORCH_ENVS",
    "AcrobotTorchEnv",
    "BatchedEnv",
    "CartPoleSwingUpEnv",
    "CartPoleSwingUpTorchEnv",
    "CartPoleTorchEnv",
    "EnvSpec",
    "MountainCarContinuousTorchEnv",
    "MountainCarTorchEnv",
    "PendulumTorchEnv",
    "get_spec",
    "make_env",
]
