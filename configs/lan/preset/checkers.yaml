# @package _global_
# Checkers (thesis §3.6.4) on a CPU budget: the default preset's 64 boards, with exploration that outlasts the
# first learning (eps 1 -> 0.05 over 300k frames instead of 50k) and Table 3.2's 2 updates per episode. With the
# default preset (eps over 50k frames, 0.65 updates per episode: ~300 updates before eps is at its floor) agent 1
# learns to eat the lemons itself and agent 2 stays idle (return 49), and neither change alone helps; with both, agent 2
# clears the lemons and agent 1 eats the apples (bench/results/lan_checkers.md). ~18 minutes here.
#   python trainers/lan_smac_like.py env=checkers preset=checkers
env:
  num_envs: 64
collector:
  total_frames: 600000
  frames_per_batch: 512
exploration:
  annealing_frames: 300000
optim:
  updates_per_episode: 2.0
checkpoint_every: 100000
time_limit_minutes: null
