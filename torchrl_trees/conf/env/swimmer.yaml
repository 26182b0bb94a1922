# Swimmer-v5 (MuJoCo). Minimum for a shipped oracle: 300 (100 unseen episodes).
# Needs gymnasium[mujoco] or gymnasium[box2d] (pip install "torchrl-trees[mujoco]").
defaults:
  - override /oracle@_global_.oracle: td3
name: swimmer
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 500000  # env frames (1 update per frame: hours on 2 cores; resume=true continues)
  eval_interval: 20000   # frames between evaluations of the deterministic actor
  eval_episodes: 10      # episodes per evaluation (seeds unseen by training)
  stop_return: null  # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
td3:                     # TD3 settings for this env (override conf/oracle/td3.yaml)
  hidden: [128, 128]     # 1 update / frame at 256 wide is ~20 ms on one core; 128 is ~4x cheaper
  gamma: 0.9999       # the RL Zoo's: Swimmer's reward pays forward motion over the whole episode
