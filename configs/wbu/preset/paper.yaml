# @package _global_
# The authors' budget: 1M steps (2M on SpaceInvaders), 16 envs x 4 steps per batch, 10,000 random steps,
# 200 WAE-MDP pre-training iterations.
collector:
  total_frames: ${env.paper_total_frames}
  steps_per_batch: 4
env:
  num_envs: 16
wae:
  random_frames: 10000
  pretrain_updates: 200
checkpoint_every: 50000
