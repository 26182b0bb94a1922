# @package _global_
# A few seconds end to end: for smoke tests and trying the pipeline out, not for results.
# Keeps the default logger (TensorBoard events in the run directory); add logger=none to skip them.
sampler:
  n_base: 2000
  n_samp: 200
  iterations: 2
  n_samples: 2000
tree:
  n_trees: 2
eval_episodes: 4
test_episodes: 4
final_episodes: 4
evaluate_oracle: false
progress: false
