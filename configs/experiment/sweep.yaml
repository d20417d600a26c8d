# @package _global_
# What every protocol sweep of this group shares (each lists it first in its defaults and sets sweep_name):
# run directories that follow from the overrides, resume=auto, one W&B group.
sweep_name: ???               # the sweep's directory under runs/<trainer>/ and its W&B group
resume: auto                  # re-launching the sweep continues interrupted runs and skips finished ones
logger:
  wandb:
    group: ${sweep_name}

hydra:
  sweep:
    dir: runs/${hydra.job.name}/${sweep_name}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        # what names a run: every override except these (they pace, bound or place a run, not what it computes)
        exclude_keys:
          - experiment
          - launcher
          - resume
          - crash_at_frames
          - num_threads
          - time_limit_minutes
          - progress.interval_s
          - logger
          - checkpoint_every
