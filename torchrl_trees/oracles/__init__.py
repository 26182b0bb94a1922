"""Oracles: deterministic TorchRL actors that label observations for the trees.

``load_oracle("pendulum")`` returns the shipped actor of an environment (``torchrl_trees/oracles/zoo/``);
``train_oracle`` trains new ones (PPO, DQN, TD3, SAC with TorchRL),
``torchrl_trees.evaluation.evaluate(actor, env, episodes=100, seed=s, backend="gym")`` measures them,
``from_sb3("model.zip", env=...)`` imports a Stable-Baselines3 / RL Zoo checkpoint.
"""

from torchrl_trees.oracles.actor import ClipAction, GreedyAction, oracle_actor
from torchrl_trees.oracles.checkpoint import (
    ZOO_DIR,
    load_checkpoint,
    load_oracle,
    save_checkpoint,
    zoo_path,
)
from torchrl_trees.oracles.networks import OracleNet
from torchrl_trees.oracles.sb3 import from_sb3
from torchrl_trees.oracles.train import (
    ALGORITHMS,
    MIN_RETURNS,
    benchmark_checkpoint,
    ship_checkpoint,
    train_oracle,
)

__all__ = [
    "ALGORITHMS",
    "MIN_RETURNS",
    "ZOO_DIR",
    "ClipAction",
    "GreedyAction",
    "OracleNet",
    "benchmark_checkpoint",
    "from_sb3",
    "load_checkpoint",
    "load_oracle",
    "oracle_actor",
    "save_checkpoint",
    "ship_checkpoint",
    "train_oracle",
    "zoo_path",
]
