"""bench/wae_mdp_fit.py: one offline WAE-MDP fit per loss setting, from the same start."""

from __future__ import annotations

import pytest

from conftest import bench_module

pytest.importorskip("popgym")


@pytest.fixture(scope="module")
def bench():
    with bench_module("wae_mdp_fit.py") as module:
        yield module


def test_settings_share_their_start_and_report_every_metric(bench):
    trainer = bench.load_trainer()
    rows = [bench.fit(trainer, "repeat_previous", setting, frames=512, iterations=3, seed=0, n_critic=1)
            for setting in ("", "wae.reconstruction_coef=1")]
    assert rows[0]["setting"] == "(env config)"
    metrics = {"reconstruction_state", "reconstruction_observation", "wasserstein_steady_state",
               "wasserstein_transition", "latent_bits_used", "saturated_logits", "code_softness",
               "state_error_hard_codes", "transition_bit_error", "next_state_error_encoder",
               "next_state_error_transition", "next_state_error_shuffled"}
    for row in rows:
        assert set(row["start"]) == set(row["end"]) == metrics
        assert 0 <= row["end"]["latent_bits_used"] <= 19  # RepeatPrevious: 20 latent bits, one the reset bit
        assert 0.0 <= row["end"]["saturated_logits"] <= 1.0 and 0.0 <= row["end"]["code_softness"] <= 0.5
        assert row["end"]["state_error_hard_codes"] > 0.0 and 0.0 <= row["end"]["transition_bit_error"] <= 1.0
        assert row["n_critic"] == 1 and row["model_steps"] == 3
    # the loss weights change the training, not the initial networks or data
    assert rows[0]["start"] == rows[1]["start"]
    assert rows[0]["end"] != rows[1]["end"]


def test_measuring_during_the_fit_does_not_change_it(bench):
    trainer = bench.load_trainer()
    plain = bench.fit(trainer, "repeat_previous", "", frames=512, iterations=4, seed=0, n_critic=2)
    measured = bench.fit(trainer, "repeat_previous", "", frames=512, iterations=4, seed=0, n_critic=2, measure_every=1)
    assert [point["iteration"] for point in measured["curve"]] == [1, 2, 3]
    assert plain["model_steps"] == measured["model_steps"] == 2
    assert plain["end"] == measured["end"]
