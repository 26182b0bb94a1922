# MountainCarContinuous-v0. Minimum for a shipped oracle: 92 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: td3  # TD3 acts bang-bang (|a| ~ 0.97): a depth-1 tree can copy
                                            # it; SAC's gentle actions (97.2) average out in leaves (18)
name: mountaincar_continuous
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 50000    # env frames
  eval_interval: 2500    # frames between evaluations of the deterministic actor
  eval_episodes: 20      # episodes per evaluation (seeds unseen by training)
  stop_return: null      # stop early once an evaluation mean reaches this (null = never)
  shaping: mountaincar_energy  # potential-based shaping by the car's mechanical energy (training only)
  shaping_scale: 30.0    # the shaping potential rises by ~30 from the valley to the flag
td3:                     # TD3 settings for this env (override conf/oracle/td3.yaml)
  exploration_sigma: 0.5 # wide Gaussian exploration: the flag is far from the valley
