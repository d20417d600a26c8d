# @package _global_
# The part of the LAN protocol [Thesis §3.6.2; Fig. 3.5] this repository runs on 2 CPU cores: 4 of Table 3.1's maps
# spanning its difficulty (2s3z easy, 3s_vs_5z and 5m_vs_6m hard, 3s5z_vs_3s6z super hard; all four are also SMAX
# maps: experiment=lan_protocol_smax) x LAN, QPLEX, QMIX, VDN, IQL, IQL without fog, LAN mean x 5 seeds x 2M
# steps, 32 greedy episodes every 10k steps. Sized for this machine (ours, not Table 3.2's): 32 battles stepped together, 256
# frames a batch, 0.5 updates per episode; about 2 hours a run. Launch a slice at a time, LAN, QPLEX and QMIX first:
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol env.map=5m_vs_6m algorithm=lan,qplex seed=0 \
#       hydra.launcher.n_jobs=2
#   python -m bench.lan_protocol        # aggregate the committed logs: bench/results/lan_protocol.md
defaults:
  - sweep
  - override /preset: default

sweep_name: lan_protocol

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
      env.map: 2s3z,3s_vs_5z,5m_vs_6m,3s5z_vs_3s6z
      algorithm: lan,qplex,qmix,vdn,iql,iql_no_fog,lan_mean
      seed: range(5)
