# Any gymnasium env, in the registry or not, by its id; the oracle is yours (no shipped one):
#   python examples/iter.py env=custom env.id=Acrobot-v1 env.reward_threshold=-100 \
#       oracle=sb3 oracle.path=my_acrobot_dqn.zip      # or oracle.path=my_oracle.pt
# The spec (spaces, step limit, threshold) comes from the env (torchrl_trees.envs.resolve_env);
# observations must be a flat Box, actions Discrete(n) or a flat Box.
defaults:
  - override /oracle@_global_.oracle: sb3
id: ???                  # the gymnasium id, e.g. LunarLanderContinuous-v3 (registry ids use the fast torch envs)
name: ${safe_name:${env.id}}   # names the run directory (the id, with / and such replaced by _)
reward_threshold: null   # mean test return that counts as solved; null = gymnasium's, else none ("threshold n/a")
max_episode_steps: null  # step limit; null = gymnasium's TimeLimit (required if the env has none)
feature_names: null      # one name per observation dimension for the rules, e.g. '[x,x_dot,theta,theta_dot]'
                         #   (null: obs_0 .. obs_{D-1}, or gymnasium's documented names for a few ids such
                         #   as LunarLanderContinuous-v3); distinct, at most 256 characters each
action_names: null       # one name per discrete action or per dimension of a continuous action
                         #   (null: action_0 .., or the documented ones)
