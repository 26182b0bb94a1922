# resolved config of this run; config hash 54100588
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
  name: mountaincar
  train:
    total_frames: 2000000
    eval_interval: 32768
    eval_episodes: 50
    stop_return: -101.0
    shaping: mountaincar_energy
    shaping_scale: 30.0
  ppo:
    num_envs: 16
    rollout_steps: 256
    entropy_coeff: 0.0
  dqn:
    total_frames: 120000
    shaping: null
    lr: 0.004
    batch_size: 128
    buffer_size: 10000
    gamma: 0.98
    target_update: 600
    frames_per_batch: 16
    utd: 0.5
    eps_end: 0.07
    eps_frames: 24000
    hidden:
    - 256
    - 256
    eval_interval: 5000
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
