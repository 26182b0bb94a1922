# Axis-parallel CART trees (scikit-learn), as a baseline.
name: cart
n_trees: 1                # CART is deterministic up to tie-breaking: one candidate is enough
params: {}                # DecisionTree{Classifier,Regressor} keyword arguments
