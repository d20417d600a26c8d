# @package _global_
# The no-argument run: WBU on RepeatPrevious(2, 8) in under 20 minutes on 2 CPU cores (ours). 150k frames with
# the authors' schedule (16 envs x 2 steps per batch, 5 WAE-MDP iterations + one belief/A2C update per batch
# [WBU code, repeat_previous.toml]; cost per batch: bench/results/wbu_speed.json); the 19-minute limit is a safety
# net (evaluate and save). A pipeline demonstration: learning needs preset=paper (1M steps).
collector:
  total_frames: 150000
time_limit_minutes: 19
