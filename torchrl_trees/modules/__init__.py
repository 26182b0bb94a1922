"""Tree modules: ``ObliqueTree`` (tensor in, tensor out)."""

from torchrl_trees.modules.tree import ObliqueTree

__all__ = ["ObliqueTree"]
