# LunarLander-v3. Minimum for a shipped oracle: 240 (100 unseen episodes).
defaults:
  - override /oracle@_global_.oracle: ppo
name: lunarlander
train:                   # budget and evaluation, for whichever algorithm
  total_frames: 3000000  # env frames (the lr anneals over them; the run stops earlier at stop_return)
  eval_interval: 65536   # frames between evaluations of the greedy actor
  eval_episodes: 20      # episodes per evaluation (seeds unseen by training)
  stop_return: 265.0     # stop early once an evaluation mean reaches this (null = never)
  shaping: null          # training-reward shaping (null = the true reward)
ppo:                     # PPO settings for this env (override conf/oracle/ppo.yaml)
  num_envs: 16           # 16 x 512 = 8192 frames per PPO batch
  rollout_steps: 512
  minibatches: 16        # minibatches of 512 frames
  gamma: 0.999
  gae_lambda: 0.98
  hidden: [128, 128]
  lr: 3.0e-4
