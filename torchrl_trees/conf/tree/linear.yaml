# OPCT splits with sparse linear leaves, for continuous actions only (a discrete env is refused before
# any work): each leaf computes a = clip(W x + b, action_low, action_high) with at most leaf_nonzeros
# non-zero weights per action dimension, a least-squares fit on the rows the splits route to it
# (torchrl_trees.fitting.fit_linear; benchmarks/linear_leaves.py compares it with constant leaves).
name: linear
n_trees: 10               # candidates per iteration (they differ by their splits' random init)
params:                   # the leaves' options below; OPCT's split hyperparameters go here too (C, max_iter, ...)
  leaf_nonzeros: 3        # non-zero weights per leaf and action dimension (0: constant leaves)
  ridge: 1.0              # ridge penalty on the standardised coefficients: shrinks leaves with few rows
  selection: forward      # the support: forward stepwise selection, or "largest" standardised coefficients
  min_leaf_rows: null     # a leaf with fewer rows keeps a constant (null: 5 * (leaf_nonzeros + 1))
