# resolved config of this run; config hash 38937632
oracle:
  algorithm: ppo
  path: null
  num_envs: 8
  rollout_steps: 128
  epochs: 4
  minibatches: 4
  hidden:
  - 64
  - 64
  activation: tanh
  lr: 0.00025
  anneal_lr: true
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
  grad_clip: 0.5
  obs_norm: true
  init_random_frames: 1000
env:
  name: lunarlander
  train:
    total_frames: 3000000
    eval_interval: 65536
    eval_episodes: 20
    stop_return: 265.0
    shaping: null
  ppo:
    num_envs: 16
    rollout_steps: 512
    minibatches: 16
    gamma: 0.999
    gae_lambda: 0.98
    hidden:
    - 128
    - 128
    lr: 0.0003
sampler:
  name: iter
  n_base: 20000
  n_samp: 1000
  iterations: 10
  only_disagreements: false
tree:
  name: cart
  n_trees: 1
  params: {}
logger:
  backend: null
depth: 2
seed: 0
eval_episodes: 100
test_episodes: 100
final_episodes: 0
evaluate_oracle: true
refine: null
progress: false
num_threads: 1
grid:
  envs:
  - lunarlander
  depths:
  - 2
  - 1
  - 3
  - 4
  seeds:
  - 0
  - 1
  - 2
  samplers:
  - iter
  trees:
  - cart
