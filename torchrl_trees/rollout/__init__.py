"""Evaluation rollouts, ``T`` policies × ``E`` episodes at once: :func:`evaluate` checks its arguments,
:func:`select_runner` picks a :class:`Runner` (the contract: ``runner.py``), the runner runs them.
One file per runner; the stepping ones share the loop of ``loop.py``."""

from torchrl_trees.rollout.envpool_env import EnvPoolRunner
from torchrl_trees.rollout.evaluator import (
    AUTO,
    BACKENDS,
    RUNNERS,
    SEARCH_BACKENDS,
    VECTORIZATIONS,
    check_backend,
    episodes_backend,
    evaluate,
    search_backend,
    select_runner,
)
from torchrl_trees.rollout.fused import FusedRunner
from torchrl_trees.rollout.gym_env import GymRunner
from torchrl_trees.rollout.loop import SteppedRunner, policy_ensemble_size
from torchrl_trees.rollout.runner import EvaluationResult, Runner, episode_seeds
from torchrl_trees.rollout.torch_env import TorchRunner
from torchrl_trees.rollout.torchrl_env import TorchRLRunner

__all__ = [
    "AUTO", "BACKENDS", "RUNNERS", "SEARCH_BACKENDS", "VECTORIZATIONS", "EnvPoolRunner", "EvaluationResult", "FusedRunner",
    "GymRunner", "Runner", "SteppedRunner", "TorchRLRunner", "TorchRunner", "check_backend",
    "episode_seeds", "episodes_backend", "evaluate", "policy_ensemble_size", "search_backend", "select_runner",
]
