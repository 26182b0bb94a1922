# PPO (torchrl ClipPPOLoss + GAE), discrete actions. The oracle is the argmax of the policy logits.
algorithm: ppo
path: null               # oracle checkpoint used by other jobs; null = the shipped zoo checkpoint
num_envs: 8              # envs stepped together
rollout_steps: 128       # steps per env per PPO batch (batch = num_envs * rollout_steps frames)
epochs: 4                # passes over each batch
minibatches: 4           # minibatches per pass
hidden: [64, 64]         # hidden widths of the policy and value MLPs
activation: tanh         # relu | tanh | elu
lr: 2.5e-4               # Adam learning rate
anneal_lr: true          # linear decay of lr to 0 over total_frames
gamma: 0.99              # discount
gae_lambda: 0.95         # GAE lambda
clip_epsilon: 0.2        # PPO ratio clip
entropy_coeff: 0.01      # entropy bonus weight
critic_coeff: 0.5        # value-loss weight
grad_clip: 0.5           # gradient-norm clip
obs_norm: true           # normalise observations by the random warm-up frames' mean/std (frozen, part of the oracle)
init_random_frames: 1000 # random frames that give the observation normalisation
