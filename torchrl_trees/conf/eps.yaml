# examples/eps.py: the distillation config with the EPS sampler by default.
defaults:
  - config
  - override sampler: eps
  - _self_

hydra:
  job:
    name: eps
