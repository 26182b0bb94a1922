# ITER (Algorithm 1): the best tree so far generates observations, the oracle relabels them.
# Every key but name is a field of torchrl_trees.collectors.IterOptions, which checks it.
name: iter
n_base: 20000             # n_b: initial samples from the oracle's own episodes
n_samp: 1000              # samples added per iteration, drawn from the best tree's evaluation episodes
iterations: 10            # I_max: iterations 0 .. I_max
only_disagreements: false # paper's variant: add only samples where tree and oracle disagree
