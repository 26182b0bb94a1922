# CartPole-SwingUp (CartPoleSwingUp-v1, this package). Minimum for a shipped oracle: 850.
defaults:
  - override /oracle@_global_.oracle: ppo
name: cartpole_swingup
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 6000000  # env frames (the lr anneals over them; the run stops earlier at stop_return)
  eval_interval: 65536   # frames between evaluations of the greedy actor
  eval_episodes: 20      # episodes per evaluation (seeds unseen by training)
  stop_return: 875.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: swingup_energy  # potential-based shaping towards the upright-at-rest energy (training only)
  shaping_scale: 10.0    # the potential rises by ~20 from hanging at rest to upright at rest
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml)
  num_envs: 16           # 16 x 256 = 4096 frames per PPO batch
  rollout_steps: 256
  gamma: 0.995           # long (1000-step) episodes
  gae_lambda: 0.95
  hidden: [128, 128]
  lr: 3.0e-4
  entropy_coeff: 0.0
