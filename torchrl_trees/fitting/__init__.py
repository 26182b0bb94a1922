"""Tree fitters: OPCT (oblique, batched torch grower), CART (scikit-learn), sklearn estimators."""

from torchrl_trees.fitting.cart import fit_cart
from torchrl_trees.fitting.estimators import OPCTClassifier, OPCTRegressor
from torchrl_trees.fitting.opct import OPCT_DEFAULTS, fit_opct
from torchrl_trees.fitting.seeds import tree_seeds

__all__ = ["OPCT_DEFAULTS", "OPCTClassifier", "OPCTRegressor", "fit_cart", "fit_opct", "tree_seeds"]
