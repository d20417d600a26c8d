# @package _global_
# The CI-sized WBU protocol: RepeatPrevious x WBU, R-A2C x 2 seeds at preset=smoke.
#   python trainers/wbu_popgym.py -m +experiment=wbu_protocol_smoke
#   python -m torchrl_statebelief.experiment.aggregate runs/wbu_popgym/wbu_protocol_smoke --out runs/wbu_report \
#       --task-key env.name env.noisy --metric eval/return
defaults:
  - sweep
  - override /preset: smoke

sweep_name: wbu_protocol_smoke

hydra:
  sweeper:
    params:
      algorithm: wbu,r_a2c
      seed: 0,1
