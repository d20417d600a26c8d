"""The planning recipe (trainers/plan_state_requests.py): config, one process and a worker pool."""

from __future__ import annotations

import json
import math

import pytest
from conftest import compose_config

from torchrl_statebelief.recipes import planning


def _config(*overrides):
    return compose_config("plan_state_requests", *overrides)


def test_default_config():
    cfg = _config()
    assert (cfg.domain.name, cfg.domain.n_corridors, cfg.planner, cfg.budget) == (
        "robot_delivery",
        3,
        "aems_sr",
        0.1,
    )
    assert cfg.bounds.upper == "fib_sr" and cfg.cost is None and cfg.workers == 1


@pytest.mark.parametrize("planner, workers", [("aems_sr", 1), ("aems", 2), ("pomcp", 1)])
def test_runs_and_writes_its_summary(tmp_path, planner, workers):
    cfg = _config(
        f"planner={planner}",
        f"workers={workers}",
        "episodes=2",
        "max_steps=3",
        "budget=0.02",
        "improve_bounds=true",
    )
    summary = planning.evaluate(cfg, tmp_path)
    assert summary["episodes"] == 2 and summary["cost"] == 0.1 and summary["domain"] == "robot_delivery_3"
    assert math.isfinite(summary["return_mean"]) and summary["expansions_per_step"] > 0
    records = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in records] == [0, 1] and all(1 <= r["steps"] <= 3 for r in records)
    assert json.loads((tmp_path / "summary.json").read_text())["planner"] == planner
    assert planning.describe(summary).startswith(f"{planner} on robot_delivery_3 (c = 0.1, 0.02 s")


def test_same_episodes_for_every_worker_count(tmp_path):
    """Episode i depends on (seed, i) only: POMCP with a fixed number of simulations is then reproducible."""
    cfg = _config("planner=aems_sr", "episodes=2", "max_steps=4", "budget=0.02", "epsilon=1.0e+9")
    one = planning.evaluate(
        cfg, tmp_path / "one"
    )  # epsilon huge: no expansion, decisions from the bounds alone
    two = planning.evaluate(
        _config("planner=aems_sr", "episodes=2", "max_steps=4", "budget=0.02", "epsilon=1.0e+9", "workers=2"),
        tmp_path / "two",
    )
    assert one["return_mean"] == two["return_mean"]
