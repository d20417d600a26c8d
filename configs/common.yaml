# Settings every trainer shares. A trainer's config lists `- common` first in its defaults.
seed: 0
device: cpu
# A checkpoint file or a run directory holding checkpoint.pt: continue that run exactly. `auto` (what the
# sweeps of configs/experiment/ set): continue the run directory's own checkpoint if it has one, else start.
resume: null
# Off a terminal (CI, nohup, a cluster job) the progress bar is hidden: one progress line (frames, frames/s,
# the last evaluation, ETA) goes to stderr every interval_s seconds instead.
progress:
  interval_s: 30

hydra:
  run:
    dir: runs/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/${hydra.job.name}/multirun_${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
