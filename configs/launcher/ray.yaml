# @package _global_
# Sweeps (-m) as Ray tasks through hydra-ray-launcher (pip install -e ".[cluster]" and ray) on a running Ray
# cluster (`ray start --head` on the head node, `ray start --address=<head>:6379` on the others).
#   python trainers/lan_smac_like.py -m +experiment=lan_protocol_full launcher=ray hydra.launcher.ray.init.address=auto
defaults:
  - override /hydra/launcher: ray

hydra:
  launcher:
    ray:
      init:
        address: null         # null: a local Ray instance; auto: the cluster this node belongs to
      remote:
        num_cpus: 1           # one core per run
        num_gpus: 0
