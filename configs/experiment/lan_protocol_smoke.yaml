# @package _global_
# The CI-sized LAN protocol: 2 maps x 2 algorithms x 2 seeds at preset=smoke (tests/test_sweeps.py).
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_smoke
#   python -m torchrl_statebelief.experiment.aggregate runs/lan_smac_like/lan_protocol_smoke --out runs/report
defaults:
  - sweep
  - override /preset: smoke

sweep_name: lan_protocol_smoke

hydra:
  sweeper:
    params:
      env.map: 3m,2s3z
      algorithm: lan,qmix
      seed: 0,1
