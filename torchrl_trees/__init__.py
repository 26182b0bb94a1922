"""torchrl-trees: distil deep-RL agents into shallow oblique decision trees, TorchRL-native.

The names a user needs, importable from the top level (each is loaded on first use, so that
``import torchrl_trees`` stays cheap)::

    from torchrl_trees import distill, load_oracle
    result = distill(load_oracle("pendulum"), "pendulum", depth=5)
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from torchrl_trees._lazy import lazy_attributes

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

_PUBLIC = {
    "distill": "torchrl_trees.distillation",
    "evaluate": "torchrl_trees.rollout",
    "fit_cart": "torchrl_trees.fitting",
    "fit_opct": "torchrl_trees.fitting",
    "from_sb3": "torchrl_trees.oracles",
    "load_oracle": "torchrl_trees.oracles",
    "make_env": "torchrl_trees.envs",
    "ObliqueTree": "torchrl_trees.modules",
    "TreePolicy": "torchrl_trees.modules",
}

__all__ = [  # noqa: RUF022 (the order of the docs: the pipeline, then its pieces)
    "distill", "load_oracle", "from_sb3", "make_env", "evaluate", "fit_opct", "fit_cart",
    "ObliqueTree", "TreePolicy",
]

if TYPE_CHECKING:
    from torchrl_trees.distillation import distill
    from torchrl_trees.envs import make_env
    from torchrl_trees.fitting import fit_cart, fit_opct
    from torchrl_trees.modules import ObliqueTree, TreePolicy
    from torchrl_trees.oracles import from_sb3, load_oracle
    from torchrl_trees.rollout import evaluate


__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC, globals())
