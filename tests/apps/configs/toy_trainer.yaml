defaults:
  - common
  - logger: csv
  - _self_

lr: 0.01
steps: 20
batch_size: 16
buffer_size: 64
checkpoint_every: 5
# Simulates a crash (os._exit) right after this step; null runs to the end.
crash_at_step: null
