"""WBU (thesis Algorithm 6) and the R-A2C baseline on POPGym and POMinAtar, with the privileged state.

The training logic is :mod:`torchrl_statebelief.recipes.wbu`; this script composes
``configs/wbu_popgym.yaml`` with the command line's overrides and runs it::

    python trainers/wbu_popgym.py                          # WBU on RepeatPrevious(2, 8), < 20 min here
    python trainers/wbu_popgym.py algorithm=r_a2c          # the GRU A2C baseline, same budget
    python trainers/wbu_popgym.py preset=paper env=position_only_cartpole seed=3 logger=wandb
    python trainers/wbu_popgym.py env=space_invaders preset=paper  # POMinAtar, 2M steps
    python trainers/wbu_popgym.py <the run's overrides> resume=runs/wbu_popgym/<timestamp>
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from torchrl_statebelief.experiment import run_directory
from torchrl_statebelief.recipes import wbu


@hydra.main(config_path="../configs", config_name="wbu_popgym", version_base="1.3")
def main(cfg: DictConfig) -> None:
    wbu.train(cfg, run_directory())


if __name__ == "__main__":
    main()
