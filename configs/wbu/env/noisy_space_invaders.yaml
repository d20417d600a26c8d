# @package _global_
# POMinAtar SpaceInvaders with masking noise: aliens of rows 0-3 x columns 2-7 shown with p 0.8, enemy bullets with
# p 2/3 [WBU code, pominatar/environments/space_invaders.py]. Latent size 19 bits [WBU code,
# noisy_space_invaders.toml]; other settings as configs/wbu/env/space_invaders.yaml.
env:
  kind: minatar
  name: SpaceInvaders
  noisy: true
  max_episode_steps: 1000
  sticky_action_prob: 0.1
  paper_total_frames: 2000000
model:
  activation: elu
wae:
  latent_bits: 19
  buffer_capacity: 20000
eval:
  episodes: 8
  num_envs: 8
