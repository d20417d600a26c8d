# WBU (thesis Algorithm 6) and the R-A2C baseline on POPGym / POMinAtar with the privileged state.
#   python trainers/wbu_popgym.py                                # WBU on RepeatPrevious(2, 8), < 20 min on this machine
#   python trainers/wbu_popgym.py algorithm=r_a2c                # the GRU A2C baseline
#   python trainers/wbu_popgym.py preset=paper env=noisy_position_only_cartpole seed=2
# Groups (configs/wbu/): env = repeat_previous | position_only_cartpole | noisy_position_only_cartpole |
# space_invaders | noisy_space_invaders (each with the authors' settings, FACTS.md);
# preset = default | paper | smoke. Order: this file, then the env file, then the preset, then the command line.
defaults:
  - common
  - logger: csv
  - _self_
  - env: repeat_previous
  - preset: default

hydra:
  searchpath:
    # configs/wbu, wherever the trainer is launched from (resolver registered by the trainer)
    - file://${wbu_config_dir:}

algorithm: wbu          # wbu | r_a2c
num_threads: 1          # torch intra-op threads (small networks; more threads only add contention here)

env:
  kind: popgym          # popgym | minatar
  name: RepeatPrevious
  num_envs: 16          # envs stepped together by the training collector (FACTS.md: 16)
  paper_total_frames: 1000000

model:
  activation: elu       # elu | leaky_relu | relu | tanh (FACTS.md: per env)
  hidden: [128, 128]    # every WAE-MDP MLP and MADE, the critics, the belief MADE

collector:
  total_frames: 1000000
  steps_per_batch: 4    # steps per env per batch (FACTS.md: 2-4); a batch is [num_envs, steps_per_batch]

wae:                    # the WAE-MDP (thesis §5.3, Algorithm 7)
  latent_bits: 20       # incl. the reset bit
  encoder_temperature: 0.67
  # The encoder's training-mode bits (WAEMDP docstring): sigmoid (the authors') | logistic | straight_through.
  # straight_through: hard bits forward, the sigmoid's gradient backward. With the authors' sigmoid our decoders read
  # the state from small variations of nearly saturated bits, so the hard codes carry nothing (state error of a
  # decoded hard code = the mean-state guess) and P̄, which models binary-ish relaxed samples, cannot fit the soft
  # codes: its decoded predictions are no better with a shuffled context. With straight_through the hard codes are
  # informative and P̄ uses its context (bench/results/wae_mdp_fit.md); P̄ itself learns the dynamics of known binary
  # codes from the Wasserstein loss alone (bench/results/wae_transition_oracle.md).
  encoder_relaxation: straight_through
  transition_temperature: 0.5
  # P̄'s logits soft-clipped to c tanh(l / c); null (the authors'): raw logits. Measured not to free a P̄ bit stuck
  # after a re-coding (7: bench/results/wae_transition_oracle_recoded_after_shift_clip7.md); transition_likelihood_coef
  # below is what does.
  transition_logit_clip: null
  min_observation_variance: 1.0e-3
  # Weight of the reconstruction term (Euclidean norms, FACTS.md). 1000, not 1: with our cost at weight 1 the
  # authors' alpha_ss / alpha_P (80-100) collapse the encoder to one saturated code (RepeatPrevious: 0 latent
  # bits used, state error at chance; bench/results/wae_mdp_fit.md), and the whole WBU run stays at the random
  # return (-0.50 after 550k steps). The authors' reconstruction cost is not ours (per-component cross-entropies
  # of their flattened spaces), so their alphas hold for a different scale; at 1000 the state is encoded as by
  # a plain auto-encoder while the transition Wasserstein still falls to ~0.
  reconstruction_coef: 1000.0
  steady_state_coef: 100.0
  transition_coef: 80.0
  gradient_penalty_coef: 10.0
  observation_gradient_penalty_coef: 100.0
  n_critic: 5           # the model steps every n_critic-th iteration, the critics every iteration
  # The steady-state regularizer over latent transitions (z, a, P̄ sample) against the latent model's own
  # (z ~ prior, a ~ latent policy, z' ~ P̄): the WAE-MDP's objective, which also trains P̄ (the authors' distillation).
  steady_state_over_transitions: true
  transition_critic_context: state   # state: the critic reads (s, o, a, z), as the authors'; latent: (z, a)
  # beta of loss_transition_nll (ours, not the thesis'): P̄ also fits the hard next codes by maximum likelihood. The
  # Wasserstein term alone cannot unlearn a confidently wrong P̄ bit after the encoder re-codes a card
  # (bench/results/wae_transition_oracle_recoded_after_shift.md); 0: the thesis' objective.
  transition_likelihood_coef: 0.0
  max_grad_norm: 100.0  # global-norm clip of the model's and of the critics' gradients (the authors'); null: none
  batch_size: 256
  lr_min: 3.0e-4        # the model
  lr_max: 1.0e-3        # the critics (also the belief loss's transition critic)
  buffer_capacity: 100000   # transitions
  random_frames: 10000  # Algorithm 6's first phase: uniform random actions
  pretrain_updates: 200 # WAE-MDP iterations after the random phase, before the first belief/A2C update
  updates_per_iteration: 1  # N_MODEL: WAE-MDP iterations per collected batch

belief:                 # BeliefUpdater + BeliefLoss (thesis §5.4)
  temperature: 0.67     # lambda_belief
  logit_clip: 7.0       # b's logits soft-clipped to 7 tanh(l / 7) (the authors' belief MADE); null: raw logits
  sub_belief_dim: 128
  hidden: [128]         # Phi^sub
  num_previous_samples: 16   # K samples of b_t in the KL's log-mean-exp
  num_belief_samples: 1      # M samples of b_{t+1} the KL averages over (the authors' n_next_state_samples: 64)
  # Weights of Eq. 5.13's KL and of the reward / transition regularizers. The authors' code (belief_a2c_worker)
  # minimises factor * (KL + w_R L_R + w_P L_P) + A2C with one Adam: FACTS.md's "belief loss factor" (1e-5 /
  # 0.1 / 1e-4) scales the whole belief loss, which Adam undoes, so the KL's weight is 1 and w_R, w_P are the
  # env files' (their reward_/transition_loss_scale_factor).
  kl_coef: 1.0
  reward_coef: 1.0
  transition_coef: 1.0
  normalizing_term: true
  # The normalising term of Eq. 5.13 is detached (it changes the KL's value, not its gradient) and costs
  # ~30% of a belief + A2C update: it is computed, and loss_belief / belief_kl logged, every n-th update.
  normalizer_every: 10
  # log O(o | z) in the KL with the variance O_sigma^2(z) under a stop-gradient (the authors' observation filter,
  # belief_worker.py: obs_variance = tf.stop_gradient(...)). With the gradient, the belief lowers its loss by moving
  # to latent points where the variance net (trained on encoder codes only) is vague: on RepeatPrevious it settled
  # where O_sigma^2 is 50x the encoder codes' and stopped reading the observation (docs/wbu.md).
  observation_variance_gradient: false
  # log O(o | z) / observation_dim in the KL and its normalising term (the authors' normalize_log_obs_filter).
  normalize_observation_log_prob: false
  # The updater's Adam. 1e-3, ten times the authors' effective rate (their belief shares A2C's Adam, 1e-4 on
  # RepeatPrevious): at 1e-4 our belief's memory grew by about a card per 100k steps (the card two steps old at 0.49
  # after 450k); refitted at 1e-3 on that run's latent model the cards 4-7 steps old rose from chance to 0.42-0.52
  # in 2,000 updates, at 1e-4 not (bench/results/wbu_belief_refit.md), and a run at 1e-3 left the random return
  # within 100k steps (docs/wbu.md). Measured on RepeatPrevious; the other envs use it untested by a sweep.
  lr: 1.0e-3
  # Polynomial decay of the updater's rate from belief.lr (at the end of the random phase) to lr_end, reached
  # lr_decay_frames later (null: at collector.total_frames, so a run cut short by time_limit_minutes stops on the way
  # and a resume with another total_frames moves the schedule), power lr_decay_power; lr_end null: constant. Only the
  # updater's Adam decays (not its transition critic's). On RepeatPrevious at a constant 1e-3 the belief's memory
  # peaked around 450k steps and then fell back while its tanh saturated (docs/wbu.md).
  lr_end: null
  lr_decay_power: 1.0
  lr_decay_frames: null
  # true (algorithm=wbu): the updater's parameters join A2C's Adam at a2c.lr (belief.lr and its decay unused; lr_end
  # must be null) and a2c.max_grad_norm clips both by one global norm, as the authors' belief_a2c_dual_optim = false.
  # The belief loss's weight against A2C's then matters through the shared clip: the authors' belief loss factor
  # (FACTS.md) multiplies kl_coef, reward_coef and transition_coef.
  shared_optimizer: false

a2c:                    # TorchRL A2CLoss + GAE on "sub_belief" (WBU) or the GRU output (R-A2C)
  hidden: [128]         # separate policy and value MLPs
  lr: 1.0e-4
  gamma: 0.99
  gae_lambda: 1.0
  critic_coef: 0.5
  entropy_coef: 1.0e-3
  loss_critic_type: l2
  max_grad_norm: 10.0
  orthogonal_init: false  # true: POPGym's baseline init (orthogonal hidden weights, N(0, 0.01^2) output weights)

r_a2c:
  hidden_size: 128      # GRU width
  input_projection: null  # a width P: Linear -> LayerNorm -> Linear -> LeakyReLU before the GRU (POPGym's GRU model)

eval:
  every: 50000          # frames between greedy evaluations
  episodes: 16
  num_envs: 16
  max_steps: null       # cap on the steps of an evaluation round (null: the episode limit)

final_episodes: 100     # final_train_return = mean over the last this-many collected episodes
log_every: 5000         # frames between training-metric rows
checkpoint_every: 50000 # frames; a final checkpoint is always written
time_limit_minutes: null  # stop training (then evaluate and save) after this much wall time
crash_at_frames: null   # testing hook: exit right after the first checkpoint at or past this frame
