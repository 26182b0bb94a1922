# Train an oracle: python examples/train_oracle.py env=<name> [oracle=ppo|dqn|td3|sac] [key=value ...]
# Precedence: conf/oracle/<algo>.yaml (algorithm hyperparameters) < env.train (the env's budget and
# evaluation settings) < env.<algo> (env-specific tweaks of that algorithm) < command line.
defaults:
  - oracle: ppo          # replaced by each env/*.yaml's default algorithm
  - env: pendulum
  - logger: tensorboard  # conf/logger/*.yaml: tensorboard, csv, none
  - _self_

seed: 0                  # seeds torch and the training envs (evaluation seeds are disjoint from it)
out: null                # best-checkpoint path; null = runs/oracles/<env>_<algo>_s<seed>.pt
benchmark_episodes: 100  # final evaluation of the best checkpoint (fresh seeds from 1_000_000); 0 = skip
ship: false              # copy the checkpoint into torchrl_trees/oracles/zoo/ if it meets the minimum
log_dir: runs/tb         # directory of the logger's files (TensorBoard events or CSV)
progress: true           # tqdm progress bar
num_threads: 1           # torch.set_num_threads (the machine is shared)
