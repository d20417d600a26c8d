"""AEMS-SR, AEMS or POMCP on Tag or RobotDelivery POMDP-SR episodes: the evaluation of [Thesis §4.7].

The logic is :mod:`torchrl_statebelief.recipes.planning`; this script composes
``configs/plan_state_requests.yaml`` with the command line's overrides and runs it::

    python trainers/plan_state_requests.py                                  # AEMS-SR, RobotDelivery-3, 0.1 s
    python trainers/plan_state_requests.py domain.name=tag planner=aems budget=0.5 improve_bounds=true
    python trainers/plan_state_requests.py planner=pomcp domain.n_corridors=7 episodes=40 workers=2
"""

from __future__ import annotations

import os

# Before NumPy loads: one core per search, and no BLAS thread stalls in the planners' small solves.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import hydra
from omegaconf import DictConfig

from torchrl_statebelief.experiment import run_directory
from torchrl_statebelief.recipes import planning


@hydra.main(config_path="../configs", config_name="plan_state_requests", version_base="1.3")
def main(cfg: DictConfig) -> None:
    print(planning.describe(planning.evaluate(cfg, run_directory("plan_state_requests"))))


if __name__ == "__main__":
    main()
