"""bench/wbu_belief_refit.py on a smoke run: one curve per learning rate, accuracies in range, the latent model frozen."""

from __future__ import annotations

import pytest
import torch

from conftest import bench_module, compose_config

pytest.importorskip("popgym")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning", "ignore::UserWarning")


@pytest.fixture(scope="module")
def bench():
    with bench_module("wbu_belief_refit.py") as module:
        yield module


def test_refit_of_a_smoke_run(bench, tmp_path, monkeypatch):
    trainer = bench.load_trainer()
    trainer.train(compose_config("wbu_popgym", "preset=smoke"), tmp_path / "wbu")
    seen = {}
    load_run = bench.load_run

    def spy(*args, **kwargs):
        loaded = load_run(*args, **kwargs)
        agent = loaded[1]
        seen["wae"] = {k: v.clone() for k, v in agent.wae_loss.wae_mdp.state_dict().items()}
        seen["updater"] = {k: v.clone() for k, v in agent.updater.state_dict().items()}
        seen["agent"] = agent
        return loaded

    monkeypatch.setattr(bench, "load_run", spy)
    row = bench.refit(trainer, tmp_path / "wbu", learning_rate=1e-3, belief_samples=2, updates=5, measure_every=2, envs=2,
                      steps_per_batch=2, eval_steps=20, samples=4, seed=0)
    assert row["learning_rate"] == 1e-3 and row["belief_samples"] == 2 and row["frames"] >= 480
    assert [point["updates"] for point in row["curve"]] == [0, 2, 4, 5]
    for point in row["curve"]:
        assert len(point["by_age"]) == 8 and all(0.0 <= v <= 1.0 for v in point["by_age"])
    assert all("belief_kl" in point for point in row["curve"][1:])
    agent = seen["agent"]
    after_wae = agent.wae_loss.wae_mdp.state_dict()
    assert all(torch.equal(after_wae[k], v) for k, v in seen["wae"].items())   # the latent model is frozen
    after_updater = agent.updater.state_dict()
    assert any(not torch.equal(after_updater[k], v) for k, v in seen["updater"].items())  # the belief is refitted
