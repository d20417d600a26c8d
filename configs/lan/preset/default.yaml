# @package _global_
# The no-argument run: LAN on MicroBattle 3m within 15 minutes on 2 CPU cores (bench/results/lan_learning.md,
# section `default`). Table 3.2's algorithm [Thesis Table 3.2] (buffer 5000 episodes, batches of 32, target copy
# every 200 updates, eps 1 -> 0.05 over 50k steps, Adam 5e-4, clip 10, 32 greedy evaluation episodes every 10k
# steps) with a CPU budget (ours): 64 battles stepped together (a batched step costs little more than a single
# one), 600k steps, 0.65 gradient updates per collected episode (Table 3.2: 2, `preset=paper`); about 29k updates.
env:
  num_envs: 64
collector:
  total_frames: 600000
  frames_per_batch: 512
optim:
  updates_per_episode: 0.65
checkpoint_every: 100000
time_limit_minutes: 14         # safety net on a busy machine: evaluate and save at 14 minutes
