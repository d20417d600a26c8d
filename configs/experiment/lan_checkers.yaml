# @package _global_
# Checkers, the credit-assignment probe [Thesis §3.6.4, Fig. 3.6]: LAN, VDN, QMIX x 3 seeds at preset=checkers
# (1.2M frames, 64 boards, eps over 600k frames; bench/results/lan_checkers.md for LAN's division of labour) with
# the thesis's QMIX; 80-115 minutes a run on one core.
#   python trainers/lan_smac_like.py -m +experiment=lan_checkers algorithm=vdn,qmix seed=0 hydra.launcher.n_jobs=2
#   python -m bench.lan_protocol --collect runs/lan_smac_like/lan_checkers
defaults:
  - sweep
  - override /env: checkers
  - override /preset: checkers

sweep_name: lan_checkers

model:
  qmix_hypernet_embed: 64      # QMIX as the thesis ran it: PyMARL's two-layer hyper-networks [PyMARL]

hydra:
  sweeper:
    params:
      algorithm: lan,vdn,qmix
      seed: range(3)
