"""Tree modules: ``ObliqueTree`` (tensor in, tensor out) and ``TreePolicy`` (the TorchRL policy)."""

from torchrl_trees.modules.persistence import load_tree, save_tree
from torchrl_trees.modules.policy import TreeAction, TreePolicy
from torchrl_trees.modules.rules import tree_to_python, tree_to_text
from torchrl_trees.modules.sklearn_import import tree_from_sklearn
from torchrl_trees.modules.tree import ObliqueTree

__all__ = [
    "ObliqueTree",
    "TreeAction",
    "TreePolicy",
    "load_tree",
    "save_tree",
    "tree_from_sklearn",
    "tree_to_python",
    "tree_to_text",
]
