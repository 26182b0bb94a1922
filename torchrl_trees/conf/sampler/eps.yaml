# EPS: a tree fitted to n_s samples of the oracle's own episodes.
# Every key but name is a field of torchrl_trees.collectors.EpsOptions, which checks it.
name: eps
n_samples: 30000          # n_s
