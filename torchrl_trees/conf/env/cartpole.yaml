# CartPole-v1. Minimum for a shipped oracle: 495 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: ppo
name: cartpole
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 300000   # env frames
  eval_interval: 10240   # frames between evaluations of the greedy actor
  eval_episodes: 50      # episodes per evaluation (seeds unseen by training)
  stop_return: 500.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
