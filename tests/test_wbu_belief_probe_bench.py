"""bench/wbu_belief_probe.py on a smoke run: errors and RepeatPrevious suit accuracies in range, bad runs named."""

from __future__ import annotations

import math

import pytest
import torch

from conftest import bench_module, compose_config

pytest.importorskip("popgym")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning", "ignore::UserWarning")


@pytest.fixture(scope="module")
def bench():
    with bench_module("wbu_belief_probe.py") as module:
        yield module


def test_probe_of_a_smoke_run(bench, tmp_path):
    trainer = bench.load_trainer()
    trainer.train(compose_config("wbu_popgym", "preset=smoke"), tmp_path / "wbu")
    row = bench.probe(trainer, tmp_path / "wbu", steps=20, envs=2, samples=4, seed=0)
    assert row["env"] == "RepeatPrevious" and row["frames"] >= 480
    for key in ("state_error_mean_guess", "state_error_encoder", "state_error_belief", "state_error_transition"):
        assert row[key] > 0.0
    for key in ("oldest_suit_encoder", "oldest_suit_belief", "oldest_suit_transition", "newest_suit_encoder",
                "newest_suit_belief"):
        assert 0.0 <= row[key] <= 1.0
    assert len(row["belief_suit_by_age"]) == 8 and all(0.0 <= v <= 1.0 for v in row["belief_suit_by_age"])
    assert row["belief_suit_by_age"][0] == row["newest_suit_belief"] and row["belief_suit_by_age"][-1] == row["oldest_suit_belief"]
    assert row["transition_suit_by_age"][-1] == row["oldest_suit_transition"]
    assert len(row["transition_suit_by_age"]) == 8 and all(0.0 <= v <= 1.0 for v in row["transition_suit_by_age"])
    assert len(row["recoding_by_age"]) == 7 and len(row["suit_code_bits_by_age"]) == 8
    assert all(b["relation"] in ("copy", "xor", "other") and 0.0 <= b["transition_error"] <= 1.0
               for bits in row["recoding_by_age"] for b in bits)
    assert 0.0 <= row["sub_belief_saturation"] <= 1.0 and row["sub_belief_spread"] >= 0.0
    assert math.isfinite(row["belief_kl"]) and math.isfinite(row["belief_kl_untrained"])
    assert row["belief_kl"] != row["belief_kl_untrained"]


def test_the_untrained_copy_resets_the_updater_only(bench, tmp_path):
    trainer = bench.load_trainer()
    trainer.train(compose_config("wbu_popgym", "preset=smoke"), tmp_path / "wbu")
    cfg, agent, _, _ = bench.load_run(trainer, tmp_path / "wbu", envs=2, seed=0)
    before = {k: v.clone() for k, v in agent.belief_loss.state_dict().items()}
    fresh = bench.untrained(agent, seed=0)
    assert all(torch.equal(v, agent.belief_loss.state_dict()[k]) for k, v in before.items())  # the run's agent intact
    trained_updater = dict(agent.updater.named_parameters())
    fresh_updater = {k: v.detach() for k, v in fresh.updater.named_parameters()}
    assert all(not torch.equal(v, fresh_updater[k]) for k, v in trained_updater.items())  # every weight re-drawn
    for name in ("wae_loss", "actor", "critic"):
        ours, theirs = getattr(agent, name).state_dict(), getattr(fresh, name).state_dict()
        assert all(torch.equal(v, theirs[k]) for k, v in ours.items()), name
    again = dict(bench.untrained(agent, seed=0).updater.named_parameters())
    assert all(torch.equal(v, again[k]) for k, v in fresh_updater.items())  # seeded
    kl = [bench.belief_kl(trainer, cfg, a, steps=6, envs=2, seed=1) for a in (fresh, fresh)]
    assert kl[0] == kl[1]                                                  # the same rollout, the same estimate
    trainer.train(compose_config("wbu_popgym", "preset=smoke", "algorithm=r_a2c"), tmp_path / "r_a2c")
    with pytest.raises(ValueError, match="algorithm='r_a2c'"):
        bench.probe(trainer, tmp_path / "r_a2c", steps=5, envs=2, samples=2, seed=0)


def test_dealt_rows_restart_at_every_reset(bench):
    is_init = torch.zeros(2, 30, 1, dtype=torch.bool)
    is_init[:, 0] = True
    is_init[1, 15] = True                                      # env 1 starts a new episode at step 15
    rows = bench.dealt_rows(is_init)
    assert rows[0].tolist() == [False] * 10 + [True] * 20
    assert rows[1].tolist() == [False] * 10 + [True] * 5 + [False] * 10 + [True] * 5


def test_recoding_names_copies_and_exclusive_ors(bench):
    envs, steps = 4, 60
    generator = torch.Generator().manual_seed(0)
    old = torch.randint(0, 2, (envs, steps, 2), generator=generator).float()
    noise = torch.randint(0, 2, (envs, steps), generator=generator).float()
    previous = torch.cat([old, torch.zeros(envs, steps, 3)], -1)     # bits 0, 1: the card's code at age 0
    following = torch.zeros(envs, steps, 5)
    following[..., 2] = 1.0 - old[..., 0]                           # negated copy
    following[..., 3] = (old[..., 0] != old[..., 1]).float()        # exclusive or
    following[..., 4] = noise                                        # unrelated
    predicted = following.expand(3, envs, steps, 5).clone()
    predicted[0, ..., 3] = 1.0 - predicted[0, ..., 3]               # P̄ wrong on bit 3 in one sample of three
    rows = torch.ones(envs, steps, dtype=torch.bool)
    out = bench.recoding(previous, following, predicted, [[0, 1], [2, 3, 4]], rows)
    assert [b["relation"] for b in out[0]] == ["copy", "xor", "other"]
    assert [b["bit"] for b in out[0]] == [2, 3, 4]
    assert [round(b["transition_error"], 6) for b in out[0]] == [0.0, round(1 / 3, 6), 0.0]


def _shifted_deck(envs: int, steps: int, cards: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """RepeatPrevious states ``s_t`` and ``s_{t+1}`` of a dealt deck (oldest card first, then 4 fractions)."""
    deck = torch.randint(0, 4, (envs, steps + cards), generator=torch.Generator().manual_seed(2))
    windows = deck.unfold(1, cards, 1)                                  # [envs, steps + 1, cards]

    def states(w):
        return torch.cat([torch.nn.functional.one_hot(w, 4).flatten(-2).float(), torch.zeros(*w.shape[:2], 4)], -1)

    return states(windows[:, :steps]), states(windows[:, 1: steps + 1])


def test_the_probe_pairs_each_cards_code_with_its_code_one_step_younger(bench):
    # a card's code (hi, lo) on even slots, (hi, hi xor lo) on odd ones: every step of its life copies hi and
    # exclusive-ors lo; pairing a card with another age's code would compare two independent cards ("other")
    envs, steps = 3, 80
    state, next_state = _shifted_deck(envs, steps)

    def code(s):
        suits = s[..., :32].reshape(*s.shape[:-1], 8, 4).argmax(-1)
        high, low = suits // 2, suits % 2
        low = torch.where(torch.arange(8) % 2 == 1, high ^ low, low)
        return torch.stack([high, low], -1).flatten(-2).float()

    previous, following = code(state), code(next_state)
    rows = torch.ones(envs, steps, dtype=torch.bool)
    codes = bench.suit_codes(following, next_state, rows)
    assert codes == [[2 * (7 - age), 2 * (7 - age) + 1] for age in range(8)]
    out = bench.recoding(previous, following, following.unsqueeze(0), codes, rows)
    assert [[b["relation"] for b in bits] for bits in out] == [["copy", "xor"]] * 7
    assert all(b["transition_error"] == 0.0 for bits in out for b in bits)
    # P̄ that carries the cards exactly scores 1 at every age but the new card's
    decoded = next_state.unsqueeze(0)
    assert bench.suit_accuracy_by_age(decoded, next_state, rows) == [1.0] * 8


def test_suit_codes_find_each_cards_bits(bench):
    envs, steps, cards = 2, 40, 8
    suits = torch.randint(0, 4, (envs, steps, cards), generator=torch.Generator().manual_seed(1))
    state = torch.cat([torch.nn.functional.one_hot(suits, 4).flatten(-2).float(), torch.zeros(envs, steps, 4)], -1)
    # card of slot j (age 7 - j) coded on bits 2j (suit's high bit) and 2j + 1 (its low bit)
    code = torch.stack([suits // 2, suits % 2], -1).flatten(-2).float()
    codes = bench.suit_codes(code, state, torch.ones(envs, steps, dtype=torch.bool))
    assert codes == [[2 * (cards - 1 - age), 2 * (cards - 1 - age) + 1] for age in range(cards)]
