# @package _global_
# experiment=lan_protocol on JaxMARL's SMAX instead of MicroBattle (the smax extra): the same 4 maps, algorithms,
# seeds, budget and CPU-sized settings; SMAX's scaled state and reward (configs/lan/env/smax.yaml).
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_smax env.map=5m_vs_6m algorithm=lan,qplex seed=0 \
#       hydra.launcher.n_jobs=2
defaults:
  - lan_protocol
  - override /env: smax

sweep_name: lan_protocol_smax
