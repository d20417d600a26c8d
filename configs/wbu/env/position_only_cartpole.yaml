# @package _global_
# POPGym PositionOnlyCartPoleEasy, the thesis's StatelessCartPole (velocities hidden) [POPGym; Thesis §5.5.1]. Every
# setting below is the authors' [WBU code, stateless_cartpole.toml] (their key in comments where the name differs).
env:
  kind: popgym
  name: PositionOnlyCartPoleEasy
  paper_total_frames: 1000000
model:
  activation: leaky_relu
collector:
  steps_per_batch: 4     # env_step_per_batch
wae:
  n_critic: 10
  updates_per_iteration: 10  # one round = n_critic critic steps + 1 model step (the authors' WAE-MDP worker)
  pretrain_updates: 2000   # start_wae = 200 rounds
  observation_gradient_penalty_coef: 50.0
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
  kl_coef: 1.0           # the authors' belief_loss_factor 0.1 scales the whole belief loss (see wbu_popgym.yaml)
  reward_coef: 0.1
  transition_coef: 50.0
  num_previous_samples: 32   # K samples of b_t (n_state_samples)
a2c:
  entropy_coef: 5.0e-4
  lr: 3.0e-4
