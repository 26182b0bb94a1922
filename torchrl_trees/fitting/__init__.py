"""Tree fitters: OPCT (oblique, batched torch grower), CART (scikit-learn), OPCT splits with sparse
linear leaves (continuous actions), sklearn estimators.

Each name is loaded on first use: fitting an OPCT needs neither scikit-learn (the estimators, CART)
nor TorchRL.
"""

from typing import TYPE_CHECKING

from torchrl_trees._lazy import lazy_attributes

_PUBLIC = {
    "LINEAR_DEFAULTS": "torchrl_trees.fitting.linear",
    "OPCT_DEFAULTS": "torchrl_trees.fitting.opct",
    "OPCTClassifier": "torchrl_trees.fitting.estimators",
    "OPCTRegressor": "torchrl_trees.fitting.estimators",
    "fit_cart": "torchrl_trees.fitting.cart",
    "fit_linear": "torchrl_trees.fitting.linear",
    "fit_linear_leaves": "torchrl_trees.fitting.linear",
    "fit_opct": "torchrl_trees.fitting.opct",
    "tree_seeds": "torchrl_trees.fitting.seeds",
}

__all__ = ["LINEAR_DEFAULTS", "OPCT_DEFAULTS", "OPCTClassifier", "OPCTRegressor", "fit_cart", "fit_linear",
           "fit_linear_leaves", "fit_opct", "tree_seeds"]

if TYPE_CHECKING:
    from torchrl_trees.fitting.cart import fit_cart
    from torchrl_trees.fitting.estimators import OPCTClassifier, OPCTRegressor
    from torchrl_trees.fitting.linear import LINEAR_DEFAULTS, fit_linear, fit_linear_leaves
    from torchrl_trees.fitting.opct import OPCT_DEFAULTS, fit_opct
    from torchrl_trees.fitting.seeds import tree_seeds


__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC, globals())
