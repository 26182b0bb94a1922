# Double DQN (torchrl QValueActor + DQNLoss), discrete actions. The oracle is the greedy action.
algorithm: dqn
path: null               # oracle checkpoint used by other jobs; null = the shipped zoo checkpoint
num_envs: 4              # envs stepped together
frames_per_batch: 16     # frames per collector batch (all envs together)
obs_norm: true           # normalise observations by the random warm-up frames' mean/std (frozen, part of the oracle)
init_random_frames: 1000 # uniformly random warm-up frames (also give the observation normalisation)
utd: 0.25                # gradient updates per collected frame
batch_size: 128          # replay minibatch
buffer_size: 100000      # replay capacity (uniform sampling)
hidden: [256, 256]       # Q-network hidden widths
lr: 5.0e-4               # Adam learning rate
gamma: 0.99              # discount
eps_init: 1.0            # epsilon-greedy start
eps_end: 0.05            # epsilon-greedy end
eps_frames: 20000        # frames of the linear epsilon decay
target_update: 500       # hard target-network update period (gradient steps)
tau: null                # soft target update rate instead of hard updates (null = hard)
grad_clip: 10.0          # gradient-norm clip
