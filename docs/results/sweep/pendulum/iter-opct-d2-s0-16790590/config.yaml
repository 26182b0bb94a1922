# resolved config of this run; config hash 16790590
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
  name: pendulum
  train:
    total_frames: 40000
    eval_interval: 2000
    eval_episodes: 20
    stop_return: null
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
depth: 2
seed: 0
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
