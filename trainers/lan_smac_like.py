"""LAN and the IQL / VDN / QMIX / QPLEX / IQL (no fog) baselines on MicroBattle, SMAX, Checkers and Spread.

The training logic is :mod:`torchrl_statebelief.recipes.lan`; this script composes
``configs/lan_smac_like.yaml`` with the command line's overrides and runs it::

    python trainers/lan_smac_like.py                        # LAN on MicroBattle 3m, < 15 min on 2 CPU cores
    python trainers/lan_smac_like.py preset=paper env.map=5m_vs_6m algorithm=qmix seed=3 logger=wandb
    python trainers/lan_smac_like.py env=checkers algorithm=vdn
    python trainers/lan_smac_like.py <the run's overrides> resume=runs/lan_smac_like/<timestamp>
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from torchrl_statebelief.experiment import run_directory
from torchrl_statebelief.recipes import lan


@hydra.main(config_path="../configs", config_name="lan_smac_like", version_base="1.3")
def main(cfg: DictConfig) -> None:
    lan.train(cfg, run_directory())


if __name__ == "__main__":
    main()
