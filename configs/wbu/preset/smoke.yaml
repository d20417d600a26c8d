# @package _global_
# A few hundred frames with small networks: wiring checks (tests), not learning.
env:
  num_envs: 4
collector:
  total_frames: 480
  steps_per_batch: 4
model:
  hidden: [32]
belief:
  sub_belief_dim: 16
  hidden: [32]
  num_previous_samples: 4
a2c:
  hidden: [32]
r_a2c:
  hidden_size: 16
wae:
  batch_size: 32
  buffer_capacity: 512
  random_frames: 64
  pretrain_updates: 3
eval:
  every: 240
  episodes: 4
  num_envs: 4
  max_steps: 40
final_episodes: 10
log_every: 32
checkpoint_every: 240
