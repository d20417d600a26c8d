"""bench.run_profile: exclusive part times (nested calls count once, absorbing parts swallow theirs), the
instrumentation undone after a run, and the 2M-step projection's arithmetic."""

from __future__ import annotations

import json
import time

import pytest

from bench import run_profile
from torchrl_statebelief.envs.microbattle import MicroBattleEnv


def test_a_nested_part_counts_for_itself_only_and_an_absorbing_part_swallows_what_it_calls():
    clock = run_profile.Clock(absorbing=("evaluation",))
    with clock.part("update"):
        time.sleep(0.02)
        with clock.part("sampling"):
            time.sleep(0.03)
    with clock.part("evaluation"):
        with clock.part("env"):  # inside an evaluation: evaluation time, not env time
            time.sleep(0.02)
    assert clock.seconds["sampling"] == pytest.approx(0.03, abs=0.015)
    assert clock.seconds["update"] == pytest.approx(0.02, abs=0.015)
    assert clock.seconds["evaluation"] == pytest.approx(0.02, abs=0.015)
    assert "env" not in clock.seconds and clock.calls == {"sampling": 1, "update": 1, "evaluation": 1}


def test_the_projection_scales_each_part_by_what_it_is_proportional_to():
    clock = run_profile.Clock()
    clock.seconds.update(
        env=2.0,
        inference=1.0,
        storage=0.5,
        sampling=0.2,
        update=4.0,
        evaluation=0.3,
        checkpoint=0.1,
        logging=0.0,
    )
    clock.calls.update(evaluation=3, checkpoint=1)
    summary = {"frames": 1000, "updates": 100}
    cfg = type("Cfg", (), {"eval": type("Eval", (), {"every": 500})(), "checkpoint_every": 1000})()
    projected = run_profile._projection(clock, summary, 9.0, cfg)
    scale = run_profile.TARGET_FRAMES / 1000 / 60
    assert projected["env"] == pytest.approx(2.0 * scale)
    assert projected["update"] == pytest.approx(4.0 * scale)  # 0.1 updates per frame at 40 ms each
    assert projected["loop and collector"] == pytest.approx((9.0 - 8.1) * scale)
    assert projected["evaluation"] == pytest.approx(0.1 * run_profile.TARGET_FRAMES / 500 / 60)


def test_a_short_profile_runs_both_settings_and_leaves_the_library_as_it_was(tmp_path, monkeypatch):
    step = MicroBattleEnv._step
    monkeypatch.setattr(run_profile, "SETTINGS", {"paper": [], "batched": ["env.num_envs=4"]})
    output = tmp_path / "run_profile.json"
    run_profile.main(["--map", "3m", "--frames", "400", "--output", str(output)])
    report = json.loads(output.read_text())
    for run in report["runs"].values():
        assert run["summary"]["frames"] >= 400 and run["parts_s"]["env"] > 0
        assert run["projected_total_minutes"] == pytest.approx(sum(run["projected_minutes"].values()))
    assert MicroBattleEnv._step is step  # uninstrumented
    assert "## paper" in output.with_suffix(".md").read_text()


def test_the_first_call_of_a_part_counts_once_in_the_projection():
    clock = run_profile.Clock()
    clock.seconds.update(env=2.0, evaluation=0.3)
    clock.first.update(env=1.0, evaluation=0.2)  # e.g. compiling the battles, the evaluation env's included
    clock.calls.update(evaluation=3, checkpoint=1)
    cfg = type("Cfg", (), {"eval": type("Eval", (), {"every": 500})(), "checkpoint_every": 1000})()
    projected = run_profile._projection(clock, {"frames": 1000, "updates": 0}, 3.0, cfg)
    target = run_profile.TARGET_FRAMES
    assert projected["env"] == pytest.approx((1.0 + 1.0 * target / 1000) / 60)
    assert projected["evaluation"] == pytest.approx((0.2 + 0.05 * (target / 500 - 1)) / 60)


def test_a_wrapped_functions_first_call_on_each_object_is_recorded_apart():
    clock = run_profile.Clock()

    class Env:
        def __init__(self, delay):
            self.delay, self.calls = delay, 0

        def step(self):
            self.calls += 1
            time.sleep(self.delay if self.calls == 1 else 0.0)  # a compile on the first step

    clock.wrap(Env, "step", "env")
    first, second = Env(0.03), Env(0.02)
    for env in (first, first, second, second):
        env.step()
    assert clock.calls["env"] == 4
    assert clock.first["env"] == pytest.approx(0.05, abs=0.015) and clock.seconds["env"] >= clock.first["env"]
