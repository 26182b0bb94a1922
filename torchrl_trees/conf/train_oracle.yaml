# Train an oracle: python examples/train_oracle.py env=<name> [oracle=ppo|dqn|td3|sac] [key=value ...]
# Precedence: conf/oracle/<algo>.yaml (algorithm hyperparameters) < env.train (the env's budget and
# evaluation settings) < env.<algo> (env-specific tweaks of that algorithm) < command line.
# env.train sets total_frames and eval_interval (frames between evaluations), and may set
# eval_episodes (default 10), stop_return (stop once an evaluation mean reaches it; default null),
# shaping (a potential of examples/train_oracle_shaping.py; default null) and shaping_scale (default 1).
defaults:
  - oracle: ppo          # replaced by each env/*.yaml's default algorithm
  - env: pendulum
  - logger: tensorboard  # conf/logger/*.yaml: tensorboard, csv, none
  - _self_

seed: 0                  # seeds torch and the training envs (evaluation seeds are disjoint from it)
backend: auto            # training envs: auto (pure torch where available, else gymnasium), torch, gym
out: null                # best-checkpoint path; null = runs/oracles/<env>_<algo>_s<seed>.pt
state_interval: 50000    # frames between training-state files <out>.state.pt (nets, optimisers, replay, counters, RNG; also written at the end); 0 = never
resume: false            # go on from <out>.state.pt (start afresh, logged, when there is none); it must be the same env, algorithm, seed, backend and hyperparameters but total_frames / stop_return
benchmark_episodes: 100  # final evaluation of the best checkpoint (seeded by 1_000_000, never used in training); 0 = skip
ship: false              # copy the checkpoint into torchrl_trees/oracles/zoo/ if it meets the minimum
log_dir: runs/tb         # directory of the logger's files (TensorBoard events or CSV)
progress: true           # tqdm progress bar
num_threads: 1           # torch.set_num_threads (small networks: one thread is fastest)
