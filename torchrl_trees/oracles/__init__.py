"""Oracles: deterministic TorchRL actors that label observations for the trees.

``load_oracle("pendulum")`` returns the shipped actor of an environment (``torchrl_trees/oracles/zoo/``,
each meeting ``MIN_RETURNS``); ``from_sb3("model.zip", env=...)`` imports a Stable-Baselines3 / RL Zoo
checkpoint. ``torchrl_trees.rollout.evaluate(actor, env, episodes=100, seed=s, backend="gym")``
measures them on gymnasium itself. New oracles are trained (PPO, DQN, TD3, SAC with TorchRL) by examples/train_oracle.py.
"""

from torchrl_trees.oracles.actor import ClipAction, GreedyAction, oracle_actor
from torchrl_trees.oracles.checkpoint import (
    BENCHMARK_SEED,
    MIN_RETURNS,
    ZOO_DIR,
    load_checkpoint,
    load_oracle,
    save_checkpoint,
    zoo_path,
)
from torchrl_trees.oracles.networks import OracleNet
from torchrl_trees.oracles.sb3 import from_sb3

__all__ = [
    "BENCHMARK_SEED",
    "MIN_RETURNS",
    "ZOO_DIR",
    "ClipAction",
    "GreedyAction",
    "OracleNet",
    "from_sb3",
    "load_checkpoint",
    "load_oracle",
    "oracle_actor",
    "save_checkpoint",
    "zoo_path",
]
