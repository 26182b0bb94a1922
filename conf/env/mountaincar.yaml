# MountainCar-v0. Minimum for a shipped oracle: -106 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: ppo
name: mountaincar
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 500000   # env frames
  eval_interval: 10240   # frames between evaluations of the greedy actor
  eval_episodes: 50      # episodes per evaluation (seeds unseen by training)
  stop_return: -100.0    # stop early once an evaluation mean reaches this (null = never)
  shaping: mountaincar_energy  # potential-based shaping by the car's mechanical energy (training only)
  shaping_scale: 100.0   # the shaping potential rises by ~100 from the valley to the flag
dqn:                     # DQN settings for this env (override conf/oracle/dqn.yaml), after RL Zoo's
  total_frames: 120000
  shaping_scale: 10.0
  lr: 4.0e-3
  batch_size: 128
  buffer_size: 10000
  gamma: 0.98
  target_update: 600
  frames_per_batch: 16
  utd: 0.5
  eps_end: 0.07
  eps_frames: 24000
  hidden: [64, 64]       # small: the machine is CPU-bound
  eval_interval: 5000
