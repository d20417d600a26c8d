# @package _global_
# The no-argument run: WBU on RepeatPrevious(2, 8) in under 20 minutes on this 2-core machine.
# With the authors' schedule (16 envs x 2 steps per batch, each batch 5 WAE-MDP iterations + one belief/A2C
# update) the learning phase ran at ~150 frames/s with 3-4 other jobs on the two cores (2026-12-15) and
# should reach ~250 on a quiet core (bench/results/wbu_speed.json: ~193 ms of WAE-MDP iterations + ~65 ms of
# belief/A2C per 32 frames); random phase + 1,000 pre-training iterations ~1 min. 150k frames; the 19-minute
# limit is a safety net (evaluate and save). A pipeline demonstration: learning needs preset=paper (1M steps).
collector:
  total_frames: 150000
time_limit_minutes: 19
