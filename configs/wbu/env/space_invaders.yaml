# @package _global_
# POMinAtar SpaceInvaders [MinAtar; Thesis §5.5.1]: direction channels dropped, bullets merged, 1,000-step limit
# [WBU code, pominatar/environments/space_invaders.py]; "state" = the full MinAtar state. Latent size (18 bits) and
# the 2M-step budget are the authors' [WBU code, space_invaders.toml]; the other WBU settings are RepeatPrevious's
# (ours: the authors' file sets its own, not adopted here). The replay buffer is smaller (600 + 300 floats per side
# of a transition).
env:
  kind: minatar
  name: SpaceInvaders
  noisy: false
  max_episode_steps: 1000
  sticky_action_prob: 0.1
  paper_total_frames: 2000000
model:
  activation: elu
wae:
  latent_bits: 18
  buffer_capacity: 20000
eval:
  episodes: 8
  num_envs: 8
