# @package _global_
# Sweeps (-m) as SLURM jobs through hydra-submitit-launcher (pip install -e ".[cluster]"): one job per run,
# each resubmittable (resume=auto continues its checkpoint). Set the resources for your cluster, e.g.
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_full launcher=slurm \
#       hydra.launcher.partition=cpu hydra.launcher.timeout_min=180 hydra.launcher.array_parallelism=100
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    timeout_min: 180          # wall-clock limit of one run's job; a longer run resumes in its next submission
    cpus_per_task: 1          # the trainers use one torch thread (num_threads) and one env process
    mem_gb: 4
    nodes: 1
    tasks_per_node: 1
    gpus_per_node: 0          # device=cuda runs: 1
    partition: null           # your cluster's partition
    array_parallelism: 64     # runs of the sweep's job array running at once
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
