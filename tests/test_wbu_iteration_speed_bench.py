"""bench/wbu_iteration_speed.py: one measurement of this checkout, its per-batch arithmetic."""

from __future__ import annotations

import pytest

from conftest import REPO_ROOT, bench_module

pytest.importorskip("popgym")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning", "ignore::UserWarning")


def test_measure_times_the_trainers_updates_and_adds_them_up():
    with bench_module("wbu_iteration_speed.py") as bench:
        row = bench.measure(REPO_ROOT, "repeat_previous", repeats=1)
    for key in ("wae_critic_only_ms", "wae_model_step_ms", "belief_a2c_update_ms", "belief_a2c_update_with_normalizer_ms"):
        assert row[key] > 0.0
    # repeat_previous: 5 WAE iterations per batch at n_critic 5 (4 critic-only, 1 model step), normaliser every 10th
    expected = (4 * row["wae_critic_only_ms"] + row["wae_model_step_ms"]
                + row["belief_a2c_update_ms"] + (row["belief_a2c_update_with_normalizer_ms"] - row["belief_a2c_update_ms"]) / 10)
    assert row["per_batch_ms"] == pytest.approx(expected)
    assert row["frames_per_batch"] == 32 and row["env_steps_per_s"] == pytest.approx(32e3 / row["per_batch_ms"])
