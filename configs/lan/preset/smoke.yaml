# @package _global_
# A few hundred frames: wiring checks (tests), not learning.
env:
  num_envs: 4
collector:
  total_frames: 320
  frames_per_batch: 32
exploration:
  annealing_frames: 200
buffer:
  capacity: 64
  batch_size: 4
optim:
  updates_per_episode: 0.5
  target_update_interval: 5
eval:
  every: 160
  episodes: 4
  num_envs: 4
log_every: 64
checkpoint_every: 160
