# @package _global_
# POPGym NoisyPositionOnlyCartPoleEasy (Gaussian noise sigma 0.1 on x and theta). Authors' settings (FACTS.md).
env:
  kind: popgym
  name: NoisyPositionOnlyCartPoleEasy
  paper_total_frames: 1000000
model:
  activation: leaky_relu
wae:
  latent_bits: 6
  encoder_temperature: 0.75
  transition_temperature: 0.75
  steady_state_coef: 80.0
  transition_coef: 80.0
  batch_size: 128
  lr_min: 5.0e-5
  lr_max: 5.0e-5
belief:
  temperature: 0.9
  kl_coef: 1.0           # Algorithm 6 weighs the KL 1; the authors' "belief loss factor" is 1.0e-4 (see wbu_popgym.yaml)
a2c:
  lr: 1.0e-4
