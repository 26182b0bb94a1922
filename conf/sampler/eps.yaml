# EPS: a tree fitted to n_s samples of the oracle's own episodes.
name: eps
n_samples: 30000          # n_s
