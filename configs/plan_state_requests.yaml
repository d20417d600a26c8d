# AEMS-SR [Thesis §4.5], AEMS [AEMS] and POMCP [POMCP] on POMDP-SR episodes with the protocol and metrics of
# [Thesis §4.7.2]: return ± s.e., expansions per step, error reduction.
#   python trainers/plan_state_requests.py                                   # AEMS-SR on RobotDelivery-3, 0.1 s, 4 episodes
#   python trainers/plan_state_requests.py domain=tag planner=aems budget=0.5 improve_bounds=true episodes=20 workers=2
#   python trainers/plan_state_requests.py planner=pomcp domain.n_corridors=5
defaults:
  - common
  - launcher: local      # sweeps (-m): local | slurm | ray (configs/launcher/)
  - _self_

domain:
  name: robot_delivery   # robot_delivery [Thesis §4.7.1] | tag [Tag]
  n_corridors: 3         # RobotDelivery only: 3, 5 or 7 in [Thesis §4.7.2]
  fail: 0.1              # RobotDelivery: a move fails with probability f (0.1; Tables 4.4, 4.5: 0.2) [Thesis §4.7.1]
  transfer: 0.8          # RobotDelivery: t, a package moves from W to a pickup point (0.8) [Thesis §4.7.1]
  expected_packages: 3   # RobotDelivery: e, packages per episode on average (3) [Thesis §4.7.1, Tables 4.3-4.5]
cost: null               # request cost; null = the thesis's: 0.1 on RobotDelivery, 1 on Tag [Thesis Table 4.1]
planner: aems_sr         # aems_sr | aems | pomcp
budget: 0.1              # seconds per decision (the thesis: 0.1, 0.5, 1 [Thesis §4.7.2])
max_expansions: null     # and at most this many expansions (POMCP: simulations) per decision; null: time only (ours)
bounds:
  upper: fib_sr          # fib_sr [Thesis §4.6.3] | qmdp_sr [Thesis §4.6.1] (the lower bound is blind)
improve_bounds: false    # online refinement at corner beliefs [Thesis §4.6.4] (AEMS-SR and AEMS)
keep_refinements: false  # one planner per worker for all its episodes: refinements carry over between episodes
epsilon: 1.0e-3          # stop a search once the root gap is at most this (ours)
pomcp_horizon: 100       # POMCP's depth limit in equivalent-POMDP steps, two per POMDP-SR step (ours)
episodes: 4
max_steps: 100           # POMDP-SR steps before an episode is cut (truncated, not terminated)
workers: 1               # processes running episodes in parallel (one thread each)
