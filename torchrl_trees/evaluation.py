"""Backwards-compatible names of :mod:`torchrl_trees.rollout` (new code imports from there)."""

from torchrl_trees.rollout import (
    BACKENDS,
    VECTORIZATIONS,
    EvaluationResult,
    check_backend,
    evaluate,
    policy_ensemble_size,
)

__all__ = ["BACKENDS", "VECTORIZATIONS", "EvaluationResult", "check_backend", "evaluate",
           "policy_ensemble_size"]
