# CSV only: <run_dir>/logs/scalars/<metric>.csv and <run_dir>/logs/config.yaml.
backends: [csv]
project: torchrl_statebelief
# null: the run directory's <trainer>/<timestamp>.
exp_name: null
wandb:
  mode: offline
  entity: null
  group: null
  tags: []
  log_env_packages: false
