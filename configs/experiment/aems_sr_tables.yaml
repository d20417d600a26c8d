# @package _global_
# The planning chapter's grids [Thesis §4.7.2, Tables 4.1-4.2]: AEMS-SR, AEMS and POMCP on RobotDelivery with 3, 5
# and 7 corridors, 0.1 / 0.5 / 1 s per decision, with and without bound improvement (POMCP has none: its
# improve_bounds=true cells repeat it), 800 episodes each (the thesis: 800 for AEMS and AEMS-SR, 400 for POMCP).
# Each run writes episodes.jsonl and summary.json; a re-launch skips the cells whose summary exists.
#   python trainers/plan_state_requests.py -m +experiment=aems_sr_tables launcher=slurm
#   python -m torchrl_statebelief.experiment.aggregate runs/plan_state_requests/aems_sr_tables --out runs/aems_report \
#       --task-key domain.n_corridors budget improve_bounds --algorithm-key planner --metric summary:return_mean
defaults:
  - sweep

sweep_name: aems_sr_tables
episodes: 800

hydra:
  sweeper:
    params:
      planner: aems_sr,aems,pomcp
      domain.n_corridors: 3,5,7
      budget: 0.1,0.5,1.0
      improve_bounds: false,true
