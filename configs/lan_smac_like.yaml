# LAN [Thesis ch. 3] and the IQL / VDN / QMIX / QPLEX / IQL-no-fog baselines on a SMAC-like env, with PyMARL's episode
# protocol [PyMARL]. Defaults are Table 3.2's [Thesis §3.6.2, Table 3.2]; presets (configs/lan/preset/) change the budget.
#   python trainers/lan_smac_like.py                           # LAN on MicroBattle 3m, < 15 min on 2 CPU cores
#   python trainers/lan_smac_like.py preset=paper env.map=5m_vs_6m algorithm=qmix seed=3
#   python trainers/lan_smac_like.py env=checkers              # the credit-assignment probe [Thesis §3.6.4]
#   python trainers/lan_smac_like.py env=spread env.n_agents=6 # partially observable MPE spread [Thesis §3.6.7]
# Groups (configs/lan/): env = microbattle | smax | checkers | spread; preset = default | paper | smoke | checkers (applied over this file).
defaults:
  - common
  - launcher: local      # sweeps (-m): local | slurm | ray (configs/launcher/)
  - logger: csv
  - env: microbattle
  - _self_
  - preset: default

hydra:
  searchpath:
    # configs/lan, wherever the trainer is launched from (resolver registered on importing torchrl_statebelief.recipes)
    - file://${lan_config_dir:}

algorithm: lan          # lan | lan_mean | iql | vdn [VDN] | qmix [QMIX] | qplex [QPLEX] | iql_no_fog [Thesis §3.6.5]
num_threads: 1          # torch intra-op threads (the envs and the updates are small)
reuse_freed_memory: true   # glibc keeps freed buffers (faster CPU updates; see torchrl_statebelief.recipes.lan)

model:
  hidden_size: 64       # agent FC and GRU width [Thesis §3.6.2]
  value_hidden_size: 128   # LAN's centralized value: embedding and its two layers [Thesis §3.6.2]
  mixing_embed_dim: 32  # QMIX's mixing network width [QMIX], QPLEX's attention width [QPLEX code]
  qmix_hypernet_embed: null   # null: TorchRL's QMixer (one-layer hyper-networks); 64: PyMARL's two-layer ones,
                              # the thesis's QMIX [PyMARL; Thesis Table 3.3] (the protocol experiments use it)
  qplex:                # QPLEX's other mixer settings: the authors' qplex_qatten_sc2 [QPLEX code]
    hypernet_embed: 64
    attention_heads: 4         # n_head
    lambda_heads: 4            # num_kernel
    lambda_layers: 1           # adv_hypernet_layers
    lambda_embed: 64           # adv_hypernet_embed
    attention_penalty: 0.001   # attend_reg_coef
  share_params: true

loss:
  gamma: 0.99
  td_lambda: null              # null: one-step TD targets, as the thesis [Thesis §3.6.2]; a λ: TD(λ) (an ablation)
  double_q: true
  mean_advantage: false        # the "LAN mean" ablation [Thesis §3.6.6, Eq. 3.20] (algorithm=lan_mean sets it)
  detach_agent_features: false
  loss_function: l2

collector:
  total_frames: 2000000        # environment steps (all battles together)
  frames_per_batch: 64         # per collector iteration, over env.num_envs battles (x workers)
  workers: 1                   # >1: TorchRL's MultiSyncCollector over that many processes of env.num_envs battles each;
                               # a resume restarts their battles (docs/experiments.md)

exploration:
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 50000      # eps 1 -> 0.05 over 50k steps [Thesis Table 3.2]

buffer:
  capacity: 5000               # episodes [Thesis Table 3.2]
  batch_size: 32               # episodes per update [Thesis Table 3.2]
  prioritized: false           # sample episodes by TD error (proportional PER) instead of uniformly [PER]
  priority_alpha: 0.6          # prioritization exponent [PER]
  priority_beta: 0.4           # importance-sampling exponent at the start, annealed linearly to 1 [PER]
  priority_eps: 1.0e-6         # added to every episode's mean TD error

optim:
  lr: 5.0e-4                   # Adam [Thesis Table 3.2]
  max_grad_norm: 10.0          # [Thesis Table 3.2]
  updates_per_episode: 2.0     # gradient updates per collected episode [Thesis Table 3.2]
  target_update_interval: 200  # gradient updates between target copies [Thesis Table 3.2]

eval:
  every: 10000                 # frames; 32 greedy episodes every 10k steps [Thesis Table 3.2; SMAC]
  episodes: 32
  num_envs: 32

log_every: 2000                # frames between training-metric rows
checkpoint_every: 50000        # frames; a final checkpoint is always written
time_limit_minutes: null       # stop training (then evaluate and save) after this much wall time
crash_at_frames: null          # testing hook: exit right after the first checkpoint at or past this frame
