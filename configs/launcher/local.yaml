# @package _global_
# Sweeps (-m) on this machine: one process per run through hydra-joblib-launcher, as many at once as cores
# (each run keeps its own num_threads, 1 by default). hydra.launcher.n_jobs=2 caps them.
defaults:
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: -1
