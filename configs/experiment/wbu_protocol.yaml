# @package _global_
# WBU's protocol [Thesis §5.6, Fig. 5.4]: WBU and R-A2C x the five POPGym / POMinAtar envs of configs/wbu/env x
# 5 seeds at preset=paper (each env's budget of the authors' code, [WBU code]). The POMinAtar envs need the
# minatar extra (pip install -e ".[minatar]").
#   python trainers/wbu_popgym.py -m +experiment=wbu_protocol launcher=slurm
#   python trainers/wbu_popgym.py -m +experiment=wbu_protocol env=repeat_previous,position_only_cartpole seed=0,1,2
#   python -m torchrl_statebelief.experiment.aggregate runs/wbu_popgym/wbu_protocol --out runs/wbu_report \
#       --task-key env.name env.noisy --metric eval/return
defaults:
  - sweep
  - override /preset: paper

sweep_name: wbu_protocol

hydra:
  sweeper:
    params:
      env: repeat_previous,position_only_cartpole,noisy_position_only_cartpole,space_invaders,noisy_space_invaders
      algorithm: wbu,r_a2c
      seed: range(5)
