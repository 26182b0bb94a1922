# SAC (torchrl SACLoss, tanh-normal policy), continuous actions. The oracle is the policy's median action.
algorithm: sac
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
lr_critic: 3.0e-4        # critic (and temperature) Adam learning rate
gamma: 0.99              # discount
tau: 0.005               # target-network soft-update rate
alpha_init: 1.0          # initial entropy temperature (auto-tuned towards -A entropy)
