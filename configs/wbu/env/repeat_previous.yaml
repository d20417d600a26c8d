# @package _global_
# POPGym RepeatPrevious(num_decks=2, k=8), the long-term-memory task [POPGym; Thesis §5.5.1]. Every setting below is
# the authors' [WBU code, repeat_previous.toml] (their key in comments where the name differs).
env:
  kind: popgym
  name: RepeatPrevious
  paper_total_frames: 1000000
model:
  activation: elu
collector:
  steps_per_batch: 2     # env_step_per_batch
wae:
  n_critic: 5
  updates_per_iteration: 5  # one round = n_critic critic steps + 1 model step (the authors' WAE-MDP worker)
  pretrain_updates: 1000   # start_wae = 200 rounds
  observation_gradient_penalty_coef: 1000.0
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
  kl_coef: 1.0           # the authors' belief_loss_factor 1.0e-5 scales the whole belief loss (see wbu_popgym.yaml)
  reward_coef: 100.0
  transition_coef: 50.0
  num_previous_samples: 32   # K samples of b_t (n_state_samples)
  normalize_observation_log_prob: true   # normalize_log_obs_filter
a2c:
  entropy_coef: 1.0e-3
  lr: 1.0e-4
