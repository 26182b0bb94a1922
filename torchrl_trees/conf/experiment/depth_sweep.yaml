# @package _global_
# The paper's Figure 2 for one env and sampler: depths 1..10, 10 seeds each.
#   python examples/iter.py -m experiment=depth_sweep env=cartpole
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      depth: range(1,11)
      seed: range(0,10)
