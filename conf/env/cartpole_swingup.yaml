# CartPole-SwingUp (CartPoleSwingUp-v1, this package). Minimum for a shipped oracle: 850.
defaults:
  - override /oracle@_global_.oracle: ppo
name: cartpole_swingup
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 1000000  # env frames
  eval_interval: 20480   # frames between evaluations of the greedy actor
  eval_episodes: 20      # episodes per evaluation (seeds unseen by training)
  stop_return: 870.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml)
  gamma: 0.995           # long (1000-step) episodes
  hidden: [128, 128]
