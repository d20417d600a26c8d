# @package _global_
# The CI-sized planning grid: AEMS-SR and AEMS on RobotDelivery-3, 2 episodes of at most 200 expansions a step.
#   python trainers/plan_state_requests.py -m +experiment=aems_sr_tables_smoke
defaults:
  - sweep

sweep_name: aems_sr_tables_smoke
episodes: 2
max_expansions: 200

hydra:
  sweeper:
    params:
      planner: aems_sr,aems
      improve_bounds: false,true
