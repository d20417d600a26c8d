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


def test_recoded_codes_exclusive_or_the_odd_cards(bench):
    state = torch.zeros(1, 36)
    for card, suit in enumerate([0, 1, 2, 3, 3, 2, 1, 0]):
        state[0, 4 * card + suit] = 1.0
    codes = bench.card_codes(state, 19, codes="recoded")
    # (hi, lo) on even slots, (hi, hi xor lo) on odd ones: suits 1 (01) and 3 (11) on odd slots become 01 and 10
    assert codes[0, :16].tolist() == [0, 0, 0, 1, 1, 0, 1, 0, 1, 1, 1, 1, 0, 1, 0, 0]
    with pytest.raises(ValueError, match="codes must be one of"):
        bench.card_codes(state, 19, codes="gray")


def test_recoded_fit_reports_copied_and_xor_bits(bench):
    run = bench.fit(bench.load_trainer(), "likelihood", frames=1024, iterations=2, n_critic=1, seed=0, points=1,
                    codes="recoded")
    point = run["curve"][-1]
    assert run["codes"] == "recoded" and 0.0 <= point["copied"] <= 1.0 and 0.0 <= point["xor"] <= 1.0
    assert abs((point["copied"] + point["xor"]) / 2 - point["shifted"]) < 1e-6
    assert len(point["xor_by_bit"]) == 7 and abs(sum(point["xor_by_bit"]) / 7 - point["xor"]) < 1e-3


def test_pretraining_on_other_codes_starts_the_curve_at_the_switch(bench):
    trainer = bench.load_trainer()
    fresh = bench.fit(trainer, "likelihood", frames=1024, iterations=2, n_critic=1, seed=0, points=1, codes="recoded")
    switched = bench.fit(trainer, "likelihood", frames=1024, iterations=2, n_critic=1, seed=0, points=1,
                         codes="recoded", pretrain_codes="shift", pretrain_iterations=800)
    assert switched["pretrain_iterations"] == 800 and fresh["pretrain_iterations"] == 0
    assert [p["iteration"] for p in switched["curve"]] == [0, 2]
    # 800 likelihood steps on the shift codes already copy the cards: the copied bits start far above chance
    assert switched["curve"][0]["copied"] > fresh["curve"][0]["copied"] + 0.1
    assert switched["curve"][0]["shifted_abs_logit"] > fresh["curve"][0]["shifted_abs_logit"]


def test_the_likelihood_override_adds_to_the_wasserstein_fit(bench):
    trainer = bench.load_trainer()
    runs = [bench.fit(trainer, "wasserstein", frames=1024, iterations=2, n_critic=1, seed=0, points=1,
                      overrides=overrides) for overrides in ((), ("wae.transition_likelihood_coef=80",))]
    # the same seed, data and first step; only P̄'s objective differs
    assert runs[0]["curve"][0] == runs[1]["curve"][0]
    assert runs[0]["curve"][-1]["shifted_abs_logit"] != runs[1]["curve"][-1]["shifted_abs_logit"]
