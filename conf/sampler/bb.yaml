# BB: n_s uniform points in the box [min - f*IQR, max + f*IQR] of the oracle's visited observations
# (clipped to the env's bounds; (cos, sin) pairs from a uniform angle), labelled by the oracle.
name: bb
n_samples: 30000          # n_s
iqr_factor: 1.5           # f
