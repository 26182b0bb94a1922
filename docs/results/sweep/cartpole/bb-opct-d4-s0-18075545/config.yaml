# resolved config of this run; config hash 18075545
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
  name: cartpole
  train:
    total_frames: 300000
    eval_interval: 10240
    eval_episodes: 50
    stop_return: 500.0
    shaping: null
sampler:
  name: bb
  n_samples: 30000
  iqr_factor: 1.5
tree:
  name: opct
  n_trees: 10
  params: {}
logger:
  backend: null
depth: 4
seed: 0
eval_episodes: 100
test_episodes: 100
final_episodes: 0
evaluate_oracle: true
progress: false
num_threads: 1
grid:
  envs:
  - mountaincar
  - mountaincar_continuous
  - cartpole
  - pendulum
  - acrobot
  - cartpole_swingup
  depths:
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  seeds:
  - 0
  - 1
  - 2
  samplers:
  - iter
  - eps
  - bb
  trees:
  - opct
