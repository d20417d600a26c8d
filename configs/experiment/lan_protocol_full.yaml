# @package _global_
# The LAN chapter's full protocol [Thesis §3.6.2, Table 3.2; Fig. 3.5, 3.7]: the 14 SMAC maps of Table 3.1 (as
# MicroBattle maps) x LAN, QPLEX, QMIX, VDN, IQL, IQL without fog, LAN mean x 10 seeds at preset=paper (2M steps,
# one battle, PyMARL's runner, the thesis's QMIX): 980 runs. On one 2-core machine a run at these settings takes hours (bench/results/run_profile.md):
# launch it on a cluster (launcher=slurm | ray); experiment=lan_protocol is the part this repository runs.
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_full launcher=slurm hydra.launcher.partition=cpu
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_full env.map=5m_vs_6m,3s5z_vs_3s6z seed=0,1,2
#   python -m torchrl_statebelief.experiment.aggregate runs/lan_smac_like/lan_protocol_full --out runs/lan_full_report
defaults:
  - sweep
  - override /preset: paper

sweep_name: lan_protocol_full

model:
  qmix_hypernet_embed: 64      # QMIX as the thesis ran it: PyMARL's two-layer hyper-networks [PyMARL]

hydra:
  sweeper:
    params:
      env.map: 2s3z,3s5z,1c3s5z,5m_vs_6m,10m_vs_11m,27m_vs_30m,3s5z_vs_3s6z,MMM2,2s_vs_1sc,3s_vs_5z,6h_vs_8z,bane_vs_bane,2c_vs_64zg,corridor
      algorithm: lan,qplex,qmix,vdn,iql,iql_no_fog,lan_mean
      seed: range(10)
