"""Environments: the registry of the paper's seven tasks, CartPole-SwingUp, the batched pure-torch
envs (:class:`BatchedEnv` subclasses, in ``TORCH_ENVS``), ``make_env`` and ``resolve_env`` (any
gymnasium or TorchRL env as a spec and a factory).

Importing this package is light (gymnasium and the registry); the torch/TorchRL parts load on first
use of their names, so that the worker processes of
:func:`~torchrl_trees.evaluation.evaluate`'s gym backend start quickly.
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
    "resolve_env": "factory",
    "ResolvedEnv": "factory",
    "BatchedEnv": "batched",
    "check_action": "actions",
    "AcrobotTorchEnv": "classic_control",
    "CartPoleTorchEnv": "classic_control",
    "MountainCarContinuousTorchEnv": "classic_control",
    "MountainCarTorchEnv": "classic_control",
    "PendulumTorchEnv": "classic_control",
    "CartPoleSwingUpEnv": "swingup",
    "CartPoleSwingUpTorchEnv": "swingup",
}


_SUBMODULES = ("actions", "batched", "classic_control", "factory", "registry", "swingup")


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
    "MountainCarContinuousTorchEnv",
    "MountainCarTorchEnv",
    "PendulumTorchEnv",
    "ResolvedEnv",
    "check_action",
    "get_spec",
    "make_env",
    "resolve_env",
]
