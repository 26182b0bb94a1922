"""Oracles: deterministic TorchRL actors that label observations for the trees."""

from torchrl_trees.oracles.actor import ClipAction, GreedyAction, oracle_actor

__all__ = ["ClipAction", "GreedyAction", "oracle_actor"]
