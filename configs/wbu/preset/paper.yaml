# @package _global_
# The authors' budget: 1M steps (2M on SpaceInvaders), 16 envs, 10,000 random steps [WBU code, total_steps,
# nbr_environments, start_interaction]; steps per batch and the WAE-MDP schedule come from the env file.
collector:
  total_frames: ${env.paper_total_frames}
env:
  num_envs: 16
wae:
  random_frames: 10000
checkpoint_every: 50000
