"""Environments: the registry of the paper's seven tasks, CartPole-SwingUp, the batched pure-torch
envs (:class:`BatchedEnv` subclasses, in ``TORCH_ENVS``), ``make_env`` and ``resolve_env`` (any
gymnasium or TorchRL env as a spec and a factory).

Importing this package is light (gymnasium and the registry); the torch/TorchRL parts load on first
use of their names, so that the worker processes of
:func:`~torchrl_trees.rollout.evaluate`'s gym backend start quickly.
"""

import gymnasium as gym

from torchrl_trees._lazy import lazy_attributes
from torchrl_trees.envs.registry import CONTROL_ENVS, ENVS, PAPER_ENVS, EnvSpec, get_spec

if "CartPoleSwingUp-v1" not in gym.registry:
    gym.register(
        id="CartPoleSwingUp-v1",
        entry_point="torchrl_trees.envs.swingup:CartPoleSwingUpEnv",
        max_episode_steps=1000,
        reward_threshold=840.0,
    )

_LAZY = {name: f"{__name__}.{module}" for module, names in {
    "factory": ("BACKENDS", "TORCH_ENVS", "make_env", "resolve_env", "ResolvedEnv"),
    "batched": ("BatchedEnv",),
    "actions": ("check_action",),
    "classic_control": ("AcrobotTorchEnv", "CartPoleTorchEnv", "MountainCarContinuousTorchEnv", "MountainCarTorchEnv",
                        "PendulumTorchEnv"),
    "swingup": ("CartPoleSwingUpEnv", "CartPoleSwingUpTorchEnv"),
}.items() for name in names}
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())

__all__ = ["BACKENDS", "CONTROL_ENVS", "ENVS", "PAPER_ENVS", "TORCH_ENVS", "AcrobotTorchEnv", "BatchedEnv", "CartPoleSwingUpEnv",
           "CartPoleSwingUpTorchEnv", "CartPoleTorchEnv", "EnvSpec", "MountainCarContinuousTorchEnv",
           "MountainCarTorchEnv", "PendulumTorchEnv", "ResolvedEnv", "check_action", "get_spec", "make_env",
           "resolve_env"]
