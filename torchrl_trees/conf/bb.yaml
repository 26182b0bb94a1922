# examples/bb.py: the distillation config with the BB sampler by default.
defaults:
  - config
  - override sampler: bb
  - _self_

hydra:
  job:
    name: bb
