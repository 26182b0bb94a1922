# MountainCar-v0. Minimum for a shipped oracle: -106 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: ppo
name: mountaincar
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 2000000  # env frames (the lr anneals over them)
  eval_interval: 32768   # frames between evaluations of the greedy actor
  eval_episodes: 50      # episodes per evaluation (seeds unseen by training)
  stop_return: -101.0    # stop early once an evaluation mean reaches this (null = never)
  shaping: mountaincar_energy  # potential-based shaping by the car's mechanical energy (training only)
  shaping_scale: 30.0    # the shaping potential rises by ~30 from the valley to the flag
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml)
  num_envs: 16           # 16 x 256 = 4096 frames per PPO batch
  rollout_steps: 256
  entropy_coeff: 0.0
dqn:                     # DQN settings for this env (override conf/oracle/dqn.yaml), after RL Zoo's
  total_frames: 120000
  shaping: null          # the true reward, as RL Zoo
  lr: 4.0e-3
  batch_size: 128
  buffer_size: 10000
  gamma: 0.98
  target_update: 600
  frames_per_batch: 16
  utd: 0.5
  eps_end: 0.07
  eps_frames: 24000
  hidden: [256, 256]
  eval_interval: 5000
