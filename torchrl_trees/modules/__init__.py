"""Tree modules: ``ObliqueTree`` (tensor in, tensor out), ``TreeAction`` (tree -> actions in an env's
encoding) and ``TreePolicy`` (the TorchRL ``TensorDictModule``)."""

from torchrl_trees.modules.policy import TreeAction, TreePolicy
from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["ObliqueTree", "TreeAction", "TreePolicy"]
