# @package _global_
# The no-argument run: WBU on RepeatPrevious(2, 8) in under 20 minutes on this 2-core machine.
# Budget from measured short runs (2026-12-14, full-size networks, 16 envs x 4 steps, one torch
# thread, both cores busy with other jobs, load average 4-5): 260-305 frames/s in the belief + A2C
# phase, i.e. per 64-frame batch ~15 ms collection + ~80 ms WAE-MDP iteration + ~150 ms belief/A2C
# update; the random phase and the 200 pre-training iterations take ~20 s. 250k frames ~ 14-16 min;
# the 19-minute limit is a safety net (evaluate and save). The authors' budget is preset=paper (1M steps).
collector:
  total_frames: 250000
time_limit_minutes: 19
