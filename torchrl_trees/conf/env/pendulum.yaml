# Pendulum-v1. Minimum for a shipped oracle: -155 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: td3  # distils better than SAC: ITER depth 5 -158 vs -169 (5 seeds)
name: pendulum
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 40000    # env frames
  eval_interval: 2000    # frames between evaluations of the deterministic actor
  eval_episodes: 20      # episodes per evaluation (seeds unseen by training)
  stop_return: null      # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
