# Hopper-v5 (MuJoCo). Minimum for a shipped oracle: 3000 (100 unseen episodes).
# Needs gymnasium[mujoco] or gymnasium[box2d] (pip install "torchrl-trees[mujoco]").
defaults:
  - override /oracle@_global_.oracle: sac
name: hopper
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 1000000  # env frames (1 update per frame: hours on 2 cores; resume=true continues)
  eval_interval: 20000   # frames between evaluations of the deterministic actor
  eval_episodes: 10      # episodes per evaluation (seeds unseen by training)
  stop_return: null  # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
sac:                     # SAC settings for this env (override conf/oracle/sac.yaml)
  hidden: [128, 128]     # 1 update / frame at 256 wide is ~20 ms on one core; 128 is ~4x cheaper
