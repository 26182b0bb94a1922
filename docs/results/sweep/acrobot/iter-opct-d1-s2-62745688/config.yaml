# resolved config of this run; config hash 62745688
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
  name: iter
  n_base: 20000
  n_samp: 1000
  iterations: 10
  only_disagreements: false
tree:
  name: opct
  n_trees: 10
  params: {}
logger:
  backend: null
depth: 1
seed: 2
eval_episodes: 100
test_episodes: 100
final_episodes: 100
evaluate_oracle: true
refine:
  generations: 150
  max_env_steps: null
  max_seconds: 240
  population: 40
  episodes: 20
  final_episodes: 100
  finalists: 4
  sigma: 0.3
  margin: null
  keep_sparsity: null
  restarts: true
progress: false
num_threads: 1
refine_episodes:
  mountaincar: 100
  pendulum: 100
