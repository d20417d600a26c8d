# @package _global_
# POPGym PositionOnlyCartPoleEasy, the thesis's StatelessCartPole (hidden velocities). Authors' settings (FACTS.md).
env:
  kind: popgym
  name: PositionOnlyCartPoleEasy
  paper_total_frames: 1000000
model:
  activation: leaky_relu
wae:
  latent_bits: 5
  encoder_temperature: 0.33
  transition_temperature: 0.75
  steady_state_coef: 80.0
  transition_coef: 50.0
  batch_size: 128
  lr_min: 5.0e-5
  lr_max: 5.0e-5
belief:
  temperature: 0.67
  kl_coef: 1.0           # Algorithm 6 weighs the KL 1; the authors' "belief loss factor" is 0.1 (see wbu_popgym.yaml)
a2c:
  lr: 3.0e-4
