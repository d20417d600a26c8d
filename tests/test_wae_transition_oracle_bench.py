"""bench/wae_transition_oracle.py: P̄ fitted on hand-made card codes of RepeatPrevious."""

from __future__ import annotations

import pytest
import torch

from conftest import bench_module

pytest.importorskip("popgym")


@pytest.fixture(scope="module")
def bench():
    with bench_module("wae_transition_oracle.py") as module:
        yield module


def test_card_codes_are_two_bits_per_card_then_zeros(bench):
    state = torch.zeros(2, 36)
    for card, suit in enumerate([0, 1, 2, 3, 3, 2, 1, 0]):
        state[0, 4 * card + suit] = 1.0
    state[1, [4 * card + 3 for card in range(8)]] = 1.0
    codes = bench.card_codes(state, 19)
    assert codes.shape == (2, 19)
    assert codes[0, :16].tolist() == [0, 0, 0, 1, 1, 0, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0]
    assert codes[1, :16].tolist() == [1.0] * 16 and (codes[:, 16:] == 0).all()


@pytest.mark.parametrize("objective", ["wasserstein", "likelihood"])
def test_fit_reports_a_curve_of_accuracies(bench, objective):
    trainer = bench.load_trainer()
    run = bench.fit(trainer, objective, frames=1024, iterations=4, n_critic=2, seed=0, points=2)
    assert [point["iteration"] for point in run["curve"]] == [0, 2, 4]
    for point in run["curve"]:
        assert all(0.0 <= point[group] <= 1.0 for group in ("shifted", "new_card", "constant"))
