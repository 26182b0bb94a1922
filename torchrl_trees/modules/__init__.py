"""Tree modules: ``ObliqueTree`` (tensor in, tensor out), ``TreeAction`` (tree -> actions in an env's
encoding) and ``TreePolicy`` (the TorchRL ``TensorDictModule``).

Each name is loaded on first use: ``ObliqueTree`` needs only torch, the policies TorchRL.
"""

from typing import TYPE_CHECKING

from torchrl_trees._lazy import lazy_attributes

_PUBLIC = {
    "ObliqueTree": "torchrl_trees.modules.tree",
    "TreeAction": "torchrl_trees.modules.policy",
    "TreePolicy": "torchrl_trees.modules.policy",
}

__all__ = ["ObliqueTree", "TreeAction", "TreePolicy"]

if TYPE_CHECKING:
    from torchrl_trees.modules.policy import TreeAction, TreePolicy
    from torchrl_trees.modules.tree import ObliqueTree


__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC, globals())
