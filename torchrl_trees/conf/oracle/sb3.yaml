# Bring your own oracle: a Stable-Baselines3 / RL Zoo .zip (PPO, A2C, DQN, TD3, DDPG, SAC; MLP policy),
# imported without SB3 and without unpickling by torchrl_trees.oracles.sb3.from_sb3:
#   python examples/iter.py env=cartpole oracle=sb3 oracle.path=tests/data/a2c_cartpole.zip
# The checkpoint's spaces are checked against the env's; the actor gives SB3's deterministic action.
algorithm: sb3
path: ???                # the SB3 .zip (required)
activation: null         # hidden activation override (e.g. ReLU, Tanh); null = from the checkpoint, else SB3's default
squash_output: null      # PPO/A2C gSDE squash_output override; null = from the checkpoint
clip_mean: null          # SAC gSDE clip_mean override; null = from the checkpoint, else 2.0
obs_normalization: null  # VecNormalize statistics: null = vec_normalize.pkl / vecnormalize.pkl beside the zip (read
                         #   without running the pickle), a .pkl or .npz path, or false for none
