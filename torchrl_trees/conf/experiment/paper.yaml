# @package _global_
# The paper's protocol (its §3.5) exactly: the defaults, without our final re-selection step.
sampler:
  n_base: 20000
  n_samp: 1000
  iterations: 10
tree:
  n_trees: 10
eval_episodes: 100
test_episodes: 100
final_episodes: 0
