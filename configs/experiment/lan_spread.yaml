# @package _global_
# [Thesis §3.6.7, Fig. 3.8]: partially observable MPE Spread with 3, 6 and 9 agents x LAN, QPLEX, QMIX, VDN, IQL x
# 3 seeds (the thesis: 10) x 2M steps, with lan_protocol's CPU-sized collection (32 envs, 256-frame batches, 0.5
# updates per episode; ours) and the thesis's QMIX; about 1-2 hours a run on one core (9 agents the longest).
#   python trainers/lan_smac_like.py -m +experiment=lan_spread env.n_agents=3 algorithm=lan,qplex seed=0 \
#       hydra.launcher.n_jobs=2
#   python -m bench.lan_protocol --collect runs/lan_smac_like/lan_spread
defaults:
  - sweep
  - override /env: spread
  - override /preset: default

sweep_name: lan_spread

model:
  qmix_hypernet_embed: 64      # QMIX as the thesis ran it: PyMARL's two-layer hyper-networks [PyMARL]
collector:
  total_frames: 2000000
  frames_per_batch: 256
env:
  num_envs: 32
optim:
  updates_per_episode: 0.5
time_limit_minutes: null

hydra:
  sweeper:
    params:
      env.n_agents: 3,6,9
      algorithm: lan,qplex,qmix,vdn,iql
      seed: range(3)
