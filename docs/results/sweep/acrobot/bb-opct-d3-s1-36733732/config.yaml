# resolved config of this run; config hash 36733732
oracle:
  algorithm: dqn
  path: null
  num_envs: 4
  frames_per_batch: 16
  obs_norm: true
  init_random_frames: 1000
  utd: 0.25
  batch_size: 128
  buffer_size: 100000
  hidden:
  - 256
  - 256
  lr: 0.0005
  gamma: 0.99
  eps_init: 1.0
  eps_end: 0.05
  eps_frames: 20000
  target_update: 500
  tau: null
  grad_clip: 10.0
env:
  name: acrobot
  train:
    total_frames: 1000000
    eval_interval: 16384
    eval_episodes: 50
    stop_return: -68.0
    shaping: acrobot_height
    shaping_scale: 5.0
  ppo:
    obs_norm: false
    num_envs: 16
    rollout_steps: 256
    gae_lambda: 0.94
    entropy_coeff: 0.0
  dqn:
    total_frames: 100000
    obs_norm: false
    lr: 0.00063
    buffer_size: 50000
    target_update: 250
    eps_end: 0.1
    eps_frames: 12000
    utd: 1.0
    hidden:
    - 256
    - 256
    eval_interval: 5000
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
depth: 3
seed: 1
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
