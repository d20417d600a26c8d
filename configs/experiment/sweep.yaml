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
        # what names a run: every override except these (they pace, bound or place a run, not what it computes:
        # the keys a resume may change, RESUME_MAY_CHANGE); Hydra matches them exactly, key by key
        exclude_keys:
          - experiment
          - launcher
          - resume
          - collector.total_frames
          - time_limit_minutes
          - crash_at_frames
          - num_threads
          - reuse_freed_memory
          - device
          - logger
          - logger.backends
          - logger.project
          - logger.exp_name
          - logger.wandb.mode
          - logger.wandb.entity
          - logger.wandb.group
          - logger.wandb.tags
          - log_every
          - checkpoint_every
          - progress
          - progress.interval_s
