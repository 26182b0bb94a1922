"""Environments: the registry of the paper's seven tasks, CartPole-SwingUp, the batched pure-torch
envs (:class:`BatchedEnv` subclasses, in ``TORCH_ENVS``) and ``make_env``.

Importing this package is light (gymnasium and the registry); the torch/TorchRL parts load on first
use of their names, so that worker processes (:class:`~torchrl_trees.envs.gym_pool.GymEnvPool`) start
quickly.
"""

import importlib

import gymnasium as gym

from torchrl_trees.envs.registry import ENVS, EnvSpec, get_spec

if "CartPoleSwingUp-v1" not in gym.registry:
    gym.register(
        id="CartPoleSwingUp-v1",
        entry_point="torchrl_trees.envs.swingup:CartPoleSwingUpEnv",
        max_episode_steps=1000,
        reward_threshold=840.0,
    )

_LAZY = {
    "BACKENDS": "factory",
    "TORCH_ENVS": "factory",
    "make_env": "factory",
    "BatchedEnv": "batched",
    "AcrobotTorchEnv": "classic_control",
    "CartPoleTorchEnv": "classic_control",
    "MountainCarContinuousTorchEnv": "classic_control",
    "MountainCarTorchEnv": "classic_control",
    "PendulumTorchEnv": "classic_control",
    "CartPoleSwingUpEnv": "swingup",
    "CartPoleSwingUpTorchEnv": "swingup",
    "GymEnvPool": "gym_pool",
}


_SUBMODULES = ("batched", "classic_control", "factory", "gym_pool", "registry", "swingup")


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _LAZY:
        value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_LAZY])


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
    "GymEnvPool",
    "MountainCarContinuousTorchEnv",
    "MountainCarTorchEnv",
    "PendulumTorchEnv",
    "get_spec",
    "make_env",
]
