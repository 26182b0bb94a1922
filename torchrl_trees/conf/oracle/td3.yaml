# TD3 (torchrl TD3Loss), continuous actions. The oracle is the deterministic actor.
algorithm: td3
path: null               # oracle checkpoint used by other jobs; null = the shipped zoo checkpoint
num_envs: 4              # envs stepped together
frames_per_batch: 100    # frames per collector batch (all envs together)
obs_norm: true           # normalise observations by the random warm-up frames' mean/std (frozen, part of the oracle)
init_random_frames: 1000 # uniformly random warm-up frames (also give the observation normalisation)
utd: 1.0                 # gradient updates per collected frame
batch_size: 256          # replay minibatch
buffer_size: 100000      # replay capacity (uniform sampling)
hidden: [256, 256]       # actor and critic hidden widths
lr_actor: 3.0e-4         # actor Adam learning rate
lr_critic: 3.0e-4        # critic Adam learning rate
gamma: 0.99              # discount
tau: 0.005               # target-network soft-update rate
policy_noise: 0.2        # target policy smoothing noise std (action units)
noise_clip: 0.5          # clip of that noise
exploration_sigma: 0.1   # std of the Gaussian exploration noise
policy_delay: 2          # actor (and target) update period in critic updates
