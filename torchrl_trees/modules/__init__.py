"""Tree modules: ``ObliqueTree`` (tensor in, tensor out), ``TreeAction`` (tree -> actions in an env's
encoding) and ``TreePolicy`` (the TorchRL ``TensorDictModule``).

Each name is loaded on first use: ``ObliqueTree`` needs only torch, the policies TorchRL.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_PUBLIC = {
    "ObliqueTree": "torchrl_trees.modules.tree",
    "TreeAction": "torchrl_trees.modules.policy",
    "TreePolicy": "torchrl_trees.modules.policy",
}

__all__ = ["ObliqueTree", "TreeAction", "TreePolicy"]

if TYPE_CHECKING:
    from torchrl_trees.modules.policy import TreeAction, TreePolicy
    from torchrl_trees.modules.tree import ObliqueTree


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchrl_trees.modules' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])
