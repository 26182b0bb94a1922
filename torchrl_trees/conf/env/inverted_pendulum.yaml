# InvertedPendulum-v5 (MuJoCo). Minimum for a shipped oracle: 1000 (100 unseen episodes).
# Needs gymnasium[mujoco] (pip install "torchrl-trees[mujoco]").
defaults:
  - override /oracle@_global_.oracle: sac
name: inverted_pendulum
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 50000    # env frames
  eval_interval: 5000   # frames between evaluations of the deterministic actor
  eval_episodes: 10      # episodes per evaluation (seeds unseen by training)
  stop_return: 1000.0    # the maximum return: stop once an evaluation reaches it
  shaping: null          # training-reward shaping (null = the true reward)
sac:                     # SAC settings for this env (override conf/oracle/sac.yaml)
  hidden: [64, 64]       # plenty for 4 -> 1; an update costs ~1/10 of 256 wide
