# @package _global_
# POMinAtar SpaceInvaders: direction channels dropped, bullets merged, 1,000-step limit; "state" = the
# full MinAtar state. FACTS.md gives only the latent size (18 bits) and the 2M-step budget for this env;
# the other WBU settings are RepeatPrevious's (elu, temperatures, coefficients, learning rates): a choice,
# not the authors'. The replay buffer is smaller (600 + 300 floats per side of a transition).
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
