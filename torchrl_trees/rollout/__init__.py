"""Evaluation rollouts: ``T`` policies (an ensemble of trees, or one actor) × ``E`` episodes at once.

:func:`evaluate` checks its arguments, :func:`select_runner` picks a :class:`Runner` (``auto``: the
first of :data:`AUTO` that can), the runner runs the episodes. One file per way of running them:
``fused.py`` (a tree and a torch env in one C loop), ``torch_env.py`` (the registry's batched torch
envs), ``gym_env.py`` (gymnasium: registry ids and a user's envs), ``envpool_env.py`` (EnvPool's C++
envs, opt-in), ``torchrl_env.py`` (copies of a user's TorchRL env). The stepping ones share the loop
of ``loop.py`` (:class:`SteppedRunner`); those that seed envs one by one, :func:`episode_seeds`.
"""

from torchrl_trees.rollout.envpool_env import EnvPoolRunner
from torchrl_trees.rollout.evaluator import (
    AUTO,
    BACKENDS,
    RUNNERS,
    VECTORIZATIONS,
    check_backend,
    episodes_backend,
    evaluate,
    select_runner,
)
from torchrl_trees.rollout.fused import FusedRunner
from torchrl_trees.rollout.gym_env import GymRunner
from torchrl_trees.rollout.loop import SteppedRunner, policy_ensemble_size
from torchrl_trees.rollout.result import EvaluationResult
from torchrl_trees.rollout.runner import Runner, episode_seeds
from torchrl_trees.rollout.torch_env import TorchRunner
from torchrl_trees.rollout.torchrl_env import TorchRLRunner

__all__ = [
    "AUTO", "BACKENDS", "RUNNERS", "VECTORIZATIONS", "EnvPoolRunner", "EvaluationResult", "FusedRunner",
    "GymRunner", "Runner", "SteppedRunner", "TorchRLRunner", "TorchRunner", "check_backend",
    "episode_seeds", "episodes_backend", "evaluate", "policy_ensemble_size", "select_runner",
]
