# BB: n_s uniform points in the box [min - f*IQR, max + f*IQR] of the oracle's visited observations
# (clipped to the env's bounds; (cos, sin) pairs from a uniform angle), labelled by the oracle.
# Every key but name is a field of torchrl_trees.collectors.BBOptions, which checks it.
name: bb
n_samples: 30000          # n_s
iqr_factor: 1.5           # f
