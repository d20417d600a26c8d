# @package _global_
# Checkers (thesis §3.6.4) on a CPU budget: the default preset's 64 boards, with exploration that outlasts the
# first learning (eps 1 -> 0.05 over 600k frames instead of 50k), Table 3.2's 2 updates per episode and 1.2M
# frames. With the default preset (eps over 50k frames, 0.65 updates per episode: ~300 updates before eps is at its
# floor) agent 1 learns to eat the lemons itself and agent 2 stays idle (return 49), and neither change alone helps;
# with both over 600k frames (eps over 300k) agent 2 clears lemons and agent 1 eats 8 of the 9 apples
# (bench/results/lan_checkers.md); over 1.2M frames two of three seeds find the division of labour, agent 1
# eating all 9 apples and no lemon (bench/results/lan_checkers_long.md). 80-100 minutes a seed here.
#   python trainers/lan_smac_like.py env=checkers preset=checkers
env:
  num_envs: 64
collector:
  total_frames: 1200000
  frames_per_batch: 512
exploration:
  annealing_frames: 600000
optim:
  updates_per_episode: 2.0
checkpoint_every: 100000
time_limit_minutes: null
