"""The planning recipe (trainers/plan_state_requests.py): config, one process and a worker pool."""

from __future__ import annotations

import json
import math

import pytest
from conftest import compose_config

from torchrl_statebelief.recipes import planning

# Decisions bounded by expansions (POMCP: simulations), not by time: the 60 s budget is a safety net only.
BUDGETED = ("budget=60.0", "max_expansions=30")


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
    assert cfg.max_expansions is None  # the time budget alone


@pytest.mark.parametrize("planner, workers", [("aems_sr", 1), ("aems", 2), ("pomcp", 1)])
def test_runs_and_writes_its_summary(tmp_path, planner, workers):
    cfg = _config(
        f"planner={planner}",
        f"workers={workers}",
        "episodes=2",
        "max_steps=3",
        *BUDGETED,
        "improve_bounds=true",
    )
    summary = planning.evaluate(cfg, tmp_path)
    assert summary["episodes"] == 2 and summary["cost"] == 0.1 and summary["domain"] == "robot_delivery_3"
    assert math.isfinite(summary["return_mean"]) and 0 < summary["expansions_per_step"] <= 30
    assert summary["max_expansions"] == 30
    records = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in records] == [0, 1] and all(1 <= r["steps"] <= 3 for r in records)
    assert json.loads((tmp_path / "summary.json").read_text())["planner"] == planner
    assert planning.describe(summary).startswith(
        f"{planner} on robot_delivery_3 (c = 0.1, 60.0 s or 30 expansions, fib_sr"
    )


def test_robot_deliverys_f_t_e_reach_the_model_and_the_summary(tmp_path):
    options = ("domain.fail=0.2", "domain.transfer=0.5", "domain.expected_packages=4", "planner=pomcp")
    assert planning.domain_options(_config(*options)) == {
        "n_corridors": 3,
        "fail": 0.2,
        "transfer": 0.5,
        "expected_packages": 4.0,
    }
    summary = planning.evaluate(_config(*options, "episodes=1", "max_steps=2", *BUDGETED), tmp_path)
    assert (summary["fail"], summary["transfer"], summary["expected_packages"]) == (0.2, 0.5, 4.0)
    with pytest.raises(ValueError, match="fail must be a probability"):
        planning.evaluate(_config("domain.fail=1.2", "episodes=1"), tmp_path / "bad")


def test_describe_without_an_expansion_limit():
    """A time budget alone, as in summaries written before ``max_expansions`` existed."""
    summary = dict(
        planner="aems_sr",
        domain="tag",
        cost=1.0,
        budget=0.1,
        upper_bound="fib_sr",
        improve_bounds=False,
        return_mean=1.0,
        return_se=0.1,
        episodes=2,
        expansions_per_step=10.0,
        error_reduction_mean=0.5,
        decision_time_p99=0.1,
    )
    assert planning.describe(summary).startswith("aems_sr on tag (c = 1.0, 0.1 s, fib_sr, refine=False)")
    assert planning.describe({**summary, "max_expansions": None}) == planning.describe(summary)


@pytest.mark.parametrize("planner", ["aems_sr", "pomcp"])
def test_same_episodes_for_every_worker_count(tmp_path, planner):
    """Episode i depends on (seed, i) only: with a fixed number of expansions (POMCP: simulations) every
    worker count gives the same episodes."""
    options = (f"planner={planner}", "episodes=2", "max_steps=4", "improve_bounds=true", *BUDGETED)
    planning.evaluate(_config(*options), tmp_path / "one")
    planning.evaluate(_config(*options, "workers=2"), tmp_path / "two")

    def episodes(run: str) -> list[str]:
        records = [json.loads(line) for line in (tmp_path / run / "episodes.jsonl").read_text().splitlines()]
        for record in records:
            record.pop("decision_times")  # the only wall-clock figures
        return [repr(record) for record in records]  # exact floats (NaN included)

    assert episodes("one") == episodes("two")
