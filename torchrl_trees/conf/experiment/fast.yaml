# @package _global_
# A first result on your own env in well under a minute on 2 cores (LunarLanderContinuous-v3, depth 5,
# env_backend=envpool: 21 s for the whole command; InvertedDoublePendulum-v5: 15 s), e.g.
#   torchrl-trees distill env=custom env.id=LunarLanderContinuous-v3 oracle=sb3 oracle.path=agent.zip \
#       depth=2 experiment=fast
# What it trades against the paper's protocol (experiment=paper): a quarter of the oracle samples
# (5,000) and 4 iterations instead of 10, 4 candidate trees instead of 10, 10 selection episodes per
# candidate instead of 100 (a noisier pick), and a 20-episode test instead of 100 (a standard error
# about 2.2x larger). Good for seeing whether a depth works; rerun without it for numbers to publish.
sampler:
  n_base: 5000
  n_samp: 1000
  iterations: 4
  n_samples: 5000
tree:
  n_trees: 4
eval_episodes: 10
test_episodes: 20
final_episodes: 10
