# Acrobot-v1. Minimum for a shipped oracle: -75 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: dqn   # the shipped oracle; PPO plateaus near -80 here
name: acrobot
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 1000000  # env frames
  eval_interval: 16384   # frames between evaluations of the greedy actor
  eval_episodes: 50      # episodes per evaluation (seeds unseen by training)
  stop_return: -68.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: acrobot_height  # potential-based shaping by the tip height (training only)
  shaping_scale: 5.0     # the potential rises by ~15 from hanging to the goal line
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml), after RL Zoo's
  obs_norm: false        # raw observations: random-policy stats under-estimate the velocities
  num_envs: 16           # 16 x 256 = 4096 frames per PPO batch
  rollout_steps: 256
  gae_lambda: 0.94
  entropy_coeff: 0.0
dqn:                     # DQN settings for this env (override conf/oracle/dqn.yaml), after RL Zoo's
  total_frames: 100000
  obs_norm: false
  lr: 6.3e-4
  buffer_size: 50000
  target_update: 250
  eps_end: 0.1
  eps_frames: 12000
  utd: 1.0
  hidden: [256, 256]
  eval_interval: 5000
  shaping: null          # the true reward, as RL Zoo
