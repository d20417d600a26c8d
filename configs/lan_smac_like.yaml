# LAN (and the IQL / VDN / QMIX / IQL-no-fog baselines) on a SMAC-like env, PyMARL's episode protocol.
#   python trainers/lan_smac_like.py                           # LAN on MicroBattle 3m, < 15 min on 2 CPU cores
#   python trainers/lan_smac_like.py preset=paper env.map=5m_vs_6m algorithm=qmix seed=3
#   python trainers/lan_smac_like.py env=checkers              # the credit-assignment probe of §3.6.4
# Groups (configs/lan/): env = microbattle | checkers; preset = default | paper | smoke | checkers (applied over this file).
defaults:
  - common
  - logger: csv
  - env: microbattle
  - _self_
  - preset: default

hydra:
  searchpath:
    # configs/lan, wherever the trainer is launched from (resolver registered by the trainer)
    - file://${lan_config_dir:}

algorithm: lan          # lan | iql | vdn | qmix | iql_no_fog
num_threads: 1          # torch intra-op threads (the envs and the updates are small)
reuse_freed_memory: true   # glibc keeps freed buffers (faster CPU updates; see trainers/lan_smac_like.py)

model:
  hidden_size: 64       # agent FC and GRU width (Table 3.2 / §3.6.2)
  value_hidden_size: 128   # LAN's centralized value: embedding and its two layers
  mixing_embed_dim: 32  # QMIX
  share_params: true

loss:
  gamma: 0.99
  double_q: true
  mean_advantage: false        # the "LAN mean" ablation of §3.6.6
  detach_agent_features: false
  loss_function: l2

collector:
  total_frames: 2000000        # environment steps (all battles together)
  frames_per_batch: 64         # per collector iteration, over env.num_envs battles

exploration:
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 50000

buffer:
  capacity: 5000               # episodes
  batch_size: 32               # episodes per update

optim:
  lr: 5.0e-4
  max_grad_norm: 10.0
  updates_per_episode: 2.0     # gradient updates per collected episode (Table 3.2)
  target_update_interval: 200  # gradient updates between target copies

eval:
  every: 10000                 # frames
  episodes: 32
  num_envs: 32

log_every: 2000                # frames between training-metric rows
checkpoint_every: 50000        # frames; a final checkpoint is always written
time_limit_minutes: null       # stop training (then evaluate and save) after this much wall time
crash_at_frames: null          # testing hook: exit right after the first checkpoint at or past this frame
