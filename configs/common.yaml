# Settings every trainer shares. A trainer's config lists `- common` first in its defaults.
seed: 0
device: cpu
# A checkpoint file or a run directory holding checkpoint.pt: continue that run exactly.
resume: null

hydra:
  run:
    dir: runs/${hydra:job.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/${hydra:job.name}/multirun_${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
  job:
    chdir: false
