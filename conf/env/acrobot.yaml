# Acrobot-v1. Minimum for a shipped oracle: -75 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: ppo
name: acrobot
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 300000   # env frames
  eval_interval: 10240   # frames between evaluations of the greedy actor
  eval_episodes: 50      # episodes per evaluation (seeds unseen by training)
  stop_return: -68.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml)
  obs_norm: false        # raw observations: random-policy stats under-estimate the velocities
dqn:                     # DQN settings for this env (override conf/oracle/dqn.yaml), after RL Zoo's
  total_frames: 100000
  obs_norm: false
  lr: 6.3e-4
  buffer_size: 50000
  target_update: 250
  eps_end: 0.1
  eps_frames: 12000
  utd: 0.5
  hidden: [64, 64]       # small: the machine is CPU-bound
  eval_interval: 5000
