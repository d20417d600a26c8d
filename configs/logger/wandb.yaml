# CSV plus W&B under the same metric names. Offline by default (no network, no login):
# `wandb sync runs/<trainer>/<timestamp>/wandb/offline-run-*` uploads a run later.
# logger.wandb.mode=online logs live (needs WANDB_API_KEY or `wandb login`); disabled turns W&B off.
defaults:
  - csv
  - _self_

backends: [csv, wandb]
