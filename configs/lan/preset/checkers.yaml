# @package _global_
# Checkers [Thesis §3.6.4] on a CPU budget: the default preset's 64 boards, exploration that outlasts the first
# learning (eps 1 -> 0.05 over 600k frames instead of Table 3.2's 50k; ours), Table 3.2's 2 updates per episode
# [Thesis Table 3.2] and 1.2M frames (ours). Why these settings: docs/lan.md, "What we tried"; results:
# bench/results/lan_checkers.md. 80-115 minutes a seed on 2 CPU cores.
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
