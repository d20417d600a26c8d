# @package _global_
# POPGym RepeatPrevious(num_decks=2, k=8) (long-term memory). Authors' settings (FACTS.md "WBU").
env:
  kind: popgym
  name: RepeatPrevious
  paper_total_frames: 1000000
model:
  activation: elu
wae:
  latent_bits: 20
  encoder_temperature: 0.67
  transition_temperature: 0.5
  steady_state_coef: 100.0
  transition_coef: 80.0
  batch_size: 256
  lr_min: 3.0e-4
  lr_max: 1.0e-3
belief:
  temperature: 0.67
  kl_coef: 1.0           # Algorithm 6 weighs the KL 1; the authors' "belief loss factor" is 1.0e-5 (see wbu_popgym.yaml)
a2c:
  lr: 1.0e-4
