# resolved config of this run; config hash 62187828
oracle:
  algorithm: td3
  path: null
  num_envs: 4
  frames_per_batch: 100
  obs_norm: true
  init_random_frames: 1000
  utd: 1.0
  batch_size: 256
  buffer_size: 100000
  hidden:
  - 256
  - 256
  lr_actor: 0.0003
  lr_critic: 0.0003
  gamma: 0.99
  tau: 0.005
  policy_noise: 0.2
  noise_clip: 0.5
  exploration_sigma: 0.1
  policy_delay: 2
env:
  name: mountaincar_continuous
  train:
    total_frames: 50000
    eval_interval: 2500
    eval_episodes: 20
    stop_return: null
    shaping: mountaincar_energy
    shaping_scale: 30.0
  td3:
    exploration_sigma: 0.5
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
seed: 2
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
