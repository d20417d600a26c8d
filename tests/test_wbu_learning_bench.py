"""bench.wbu_learning: seeds run once, cut-off and time-limited seeds continued, finished seeds recorded in
the result JSON, variants kept apart from the canonical experiments, the report rebuilt from the records."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from bench import wbu_learning as bench

pytest.importorskip("popgym")

pytestmark = pytest.mark.filterwarnings(
    "ignore::DeprecationWarning", "ignore::FutureWarning", "ignore::UserWarning"
)

RESULT = Path(bench.__file__).parent / "results" / "wbu_learning.json"


def _config(*overrides):
    from conftest import compose_config

    return compose_config("wbu_popgym", *overrides)


def test_a_finished_seed_is_not_run_again_and_a_cut_off_one_resumes(tmp_path):
    run_dir = bench.run_dir_for(tmp_path, "x", "repeat_previous", "wbu", 3)
    command = bench.seed_command("repeat_previous", "wbu", 3, run_dir, ["preset=paper"])
    assert "seed=3" in command and f"hydra.run.dir={run_dir}" in command
    assert not any("resume=" in c for c in command)
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").touch()
    assert bench.seed_command("repeat_previous", "wbu", 3, run_dir, [])[-1] == f"resume={run_dir}"
    (run_dir / "final_model.pt").touch()
    assert bench.seed_command("repeat_previous", "wbu", 3, run_dir, []) is None


def test_a_time_limited_seed_continues_given_a_longer_limit(tmp_path):
    run_dir = bench.run_dir_for(tmp_path, "x", "repeat_previous", "wbu", 0)
    run_dir.mkdir(parents=True)
    for name in ("checkpoint.pt", "final_model.pt"):
        (run_dir / name).touch()
    (run_dir / "summary.json").write_text(json.dumps({"stopped_early": True, "elapsed_s": 9001.5}))

    def command(*overrides):
        return bench.seed_command("repeat_previous", "wbu", 0, run_dir, list(overrides))

    for limit in ("150", "120"):  # the limit it stopped at, or a shorter one
        assert command(f"time_limit_minutes={limit}") is None
    for overrides in (["preset=paper", "time_limit_minutes=310"], ["time_limit_minutes=null"]):
        assert command(*overrides)[-1] == f"resume={run_dir}"
    assert command("preset=default") is None  # a preset's own limit is not seen
    (run_dir / "summary.json").write_text(json.dumps({"stopped_early": False, "elapsed_s": 9001.5}))
    assert command("time_limit_minutes=310") is None
    (run_dir / "summary.json").write_text(json.dumps({"stopped_early": True, "elapsed_s": 9001.5}))
    (run_dir / "checkpoint.pt").unlink()  # nothing to continue from
    assert command("time_limit_minutes=310") is None


def test_a_time_limited_seed_continues_to_its_budget_and_its_record_is_replaced(tmp_path):
    from torchrl_statebelief.experiment import load_checkpoint
    from torchrl_statebelief.recipes import wbu

    runs, result = tmp_path / "runs", {"cells": {}}
    run_dir = bench.run_dir_for(runs, "x", "repeat_previous", "r_a2c", 0)

    def record(limit: str) -> list[str]:
        overrides = ["preset=smoke", f"time_limit_minutes={limit}"]
        return bench.record_finished_runs(runs, "x", result, {("repeat_previous", "r_a2c"): overrides})

    cut = wbu.train(_config("preset=smoke", "algorithm=r_a2c", "time_limit_minutes=0"), run_dir)
    assert cut["stopped_early"] and cut["frames"] < 480
    assert record("0") == ["repeat_previous/r_a2c/0"]
    spent = wbu.train(
        _config("preset=smoke", "algorithm=r_a2c", "time_limit_minutes=0", f"resume={run_dir}"), run_dir
    )
    assert spent == cut  # a spent limit: nothing resumed, nothing rewritten
    assert record("0") == []
    assert bench.seed_command("repeat_previous", "r_a2c", 0, run_dir, ["time_limit_minutes=null"]) is not None
    trained_s = load_checkpoint(run_dir / "checkpoint.pt", restore_rng=False)["counters"]["elapsed"]
    done = wbu.train(_config("preset=smoke", "algorithm=r_a2c", f"resume={run_dir}"), run_dir)
    # the clock goes on from the checkpoint's (the cut run's summary also counts its final evaluation and
    # plot)
    assert done["frames"] == 480 and not done["stopped_early"] and done["elapsed_s"] > trained_s
    assert bench.seed_command("repeat_previous", "r_a2c", 0, run_dir, ["time_limit_minutes=null"]) is None
    assert record("null") == ["repeat_previous/r_a2c/0"]  # the record replaced
    (run,) = result["cells"]["repeat_previous/r_a2c"]["runs"]
    assert run["summary"]["frames"] == 480 and run["curves"]["eval/return"][-1][0] == 480
    assert result["cells"]["repeat_previous/r_a2c"]["overrides"] == ["preset=smoke"]


def test_only_a_time_limited_seed_keeps_its_checkpoint(tmp_path):
    jobs = []
    for seed, stopped_early in ((0, True), (1, False)):
        run_dir = bench.run_dir_for(tmp_path, "x", "repeat_previous", "wbu", seed)
        run_dir.mkdir(parents=True)
        (run_dir / "checkpoint.pt").touch()
        summary = json.dumps({"stopped_early": stopped_early, "elapsed_s": 1.0})
        write = f"open({str(run_dir / 'summary.json')!r}, 'w').write({summary!r})"
        jobs.append((run_dir, [sys.executable, "-c", write]))
    assert bench.run_jobs(jobs, workers=2, keep_checkpoints=False) == []
    assert [(run_dir / "checkpoint.pt").is_file() for run_dir, _ in jobs] == [True, False]


def _finished_run(run_dir: Path, *, seed: int, final_return: float, curve: bool = True) -> None:
    (run_dir / "logs" / "scalars" / "eval").mkdir(parents=True)
    if curve:
        (run_dir / "logs" / "scalars" / "eval" / "return.csv").write_text(f"0,-0.5\n50000,{final_return}\n")
    (run_dir / "final_model.pt").touch()
    summary = {
        "seed": seed,
        "frames": 50000,
        "stopped_early": False,
        "final_return": final_return,
        "final_train_return": final_return - 0.1,
        "frames_per_s": 100.0,
        "elapsed_s": 500.0,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary))


def test_finished_runs_of_the_called_cells_are_recorded_and_every_recorded_cell_is_reported(tmp_path):
    runs, result = tmp_path / "runs", {"cells": {}}
    for env, algorithm, seed in [("repeat_previous", "r_a2c", 0), ("position_only_cartpole", "wbu", 2)]:
        _finished_run(bench.run_dir_for(runs, "x", env, algorithm, seed), seed=seed, final_return=0.0)
    cut_off = bench.run_dir_for(runs, "x", "repeat_previous", "r_a2c", 5)
    cut_off.mkdir(parents=True)
    (cut_off / "checkpoint.pt").touch()  # not finished: no record
    (runs / "x" / "repeat_previous" / "r_a2c" / "notes").mkdir()  # not a seed directory
    cells = {("repeat_previous", "r_a2c"): ["preset=paper"], ("repeat_previous", "wbu"): ["preset=paper"]}
    assert bench.record_finished_runs(runs, "x", result, cells) == ["repeat_previous/r_a2c/0"]
    cells = {("position_only_cartpole", "wbu"): ["preset=paper", "time_limit_minutes=9"]}
    assert bench.record_finished_runs(runs, "x", result, cells) == ["position_only_cartpole/wbu/2"]
    assert result["cells"]["position_only_cartpole/wbu"]["overrides"] == ["preset=paper"]
    rows = bench.aggregate(result)["rows"]
    assert [(row["env"], row["algorithm"], row["seeds"]) for row in rows] == [
        ("repeat_previous", "r_a2c", [0]),
        ("position_only_cartpole", "wbu", [2]),
    ]


def test_seeds_finished_in_different_sessions_add_up(tmp_path, monkeypatch):
    runs, output = tmp_path / "runs", tmp_path / "out" / "x.json"
    call = ["--envs", "repeat_previous", "--algorithms", "wbu", "--runs", str(runs), "--output", str(output)]
    _finished_run(bench.run_dir_for(runs, "x", "repeat_previous", "wbu", 0), seed=0, final_return=0.8)
    bench.main([*call, "--seeds", "0", "--overrides", "time_limit_minutes=150"])
    shutil.rmtree(runs)  # the next session starts without runs/
    _finished_run(
        bench.run_dir_for(runs, "x", "repeat_previous", "wbu", 1), seed=1, final_return=0.6, curve=False
    )
    monkeypatch.setattr(bench, "run_jobs", lambda jobs, **_: [] if not jobs else pytest.fail(f"ran {jobs}"))
    result = bench.main([*call, "--seeds", "0", "1"])  # another time limit: the same experiment
    (row,) = result["rows"]
    assert row["seeds"] == [0, 1] and row["final_eval_return"]["mean"] == pytest.approx(0.7)
    assert [p["seeds"] for p in result["curves"]["repeat_previous/wbu"]["eval/return"]] == [1, 1]  # 1: no CSV
    assert json.loads(output.read_text())["cells"] == result["cells"]
    assert "| wbu | 0, 1 | 50,000 | 0.700 ± 0.100 |" in output.with_suffix(".md").read_text()


def test_a_variant_is_refused_before_anything_trains(tmp_path, monkeypatch):
    output = tmp_path / "x.json"
    shutil.copy(RESULT, output)
    monkeypatch.setattr(bench, "run_jobs", lambda *a, **k: pytest.fail("trained before refusing"))
    with pytest.raises(SystemExit, match="repeat_previous wbu runs recorded there"):
        bench.main(
            ["--runs", str(tmp_path / "runs"), "--output", str(output), "--overrides", "preset=default"]
        )
    assert output.read_text() == RESULT.read_text()


def test_mean_and_standard_error():
    mean, se = bench.mean_se([1.0, 2.0, 3.0, None])
    assert mean == 2.0 and abs(se - 1.0 / 3**0.5) < 1e-12
    assert bench.mean_se([0.5]) == (0.5, None) and bench.mean_se([]) == (None, None)
    curve = bench._curve_mean_se([[(10, 1.0), (90, 3.0)], [(15, 3.0), (95, 5.0)]], bins=2)
    assert [(p["mean"], p["seeds"]) for p in curve] == [(2.0, 2), (4.0, 2)]


def test_overrides_go_on_top_of_the_canonical_ones_and_a_variant_is_refused(tmp_path):
    canonical = bench.EXPERIMENTS["repeat_previous"]["wbu"]
    assert bench.cell_overrides("repeat_previous", "wbu", []) == canonical
    longer = bench.cell_overrides("repeat_previous", "wbu", ["time_limit_minutes=150"])
    assert longer == [*canonical, "time_limit_minutes=150"]
    smoke = bench.cell_overrides("repeat_previous", "wbu", ["preset=smoke"])
    assert smoke[0] == "preset=smoke" and "preset=paper" not in smoke
    result = json.loads(RESULT.read_text())
    bench.check_overrides(result, "repeat_previous", "wbu", longer, RESULT)  # a time limit is no variant
    bench.check_overrides(result, "repeat_previous", "wbu", list(reversed(canonical)), RESULT)  # order-free
    variant = bench.cell_overrides("repeat_previous", "wbu", ["a2c.lr=1e-4"])
    with pytest.raises(SystemExit, match="another --output"):
        bench.check_overrides(result, "repeat_previous", "wbu", variant, RESULT)
    with pytest.raises(SystemExit, match="another --output"):
        bench.main(["--envs", "repeat_previous", "--overrides", "a2c.lr=1e-4", "--output", str(RESULT)])
    bench.check_overrides({"cells": {}}, "repeat_previous", "wbu", variant, tmp_path / "variant.json")


def test_the_report_is_rebuilt_from_the_recorded_runs(tmp_path):
    """The committed result set: the numbers the docs quote come back from its records alone."""
    output = tmp_path / "wbu_learning.json"
    shutil.copy(RESULT, output)
    result = bench.main(["--report-only", "--output", str(output)])
    committed = json.loads(RESULT.read_text())
    assert result["rows"] == committed["rows"] and result["cells"] == committed["cells"]
    rows = {(row["env"], row["algorithm"]): row for row in result["rows"]}
    for (env, algorithm), (mean, se, seeds) in {
        ("repeat_previous", "wbu"): (0.921, 0.060, 3),
        ("repeat_previous", "r_a2c"): (-0.392, 0.009, 3),
        ("position_only_cartpole", "wbu"): (0.836, 0.071, 5),
        ("noisy_position_only_cartpole", "wbu"): (0.385, 0.088, 3),
    }.items():
        final = rows[env, algorithm]["final_eval_return"]
        assert (round(final["mean"], 3), round(final["se"], 3)) == (mean, se)
        assert len(rows[env, algorithm]["seeds"]) == seeds
    markdown = output.with_suffix(".md").read_text()
    assert "| wbu | 0, 1, 2 | 1,000,000 / 684,608 / 676,672 (time limit) | 0.921 ± 0.060 |" in markdown
    assert markdown.count("\n## ") == 3 and output.with_suffix(".png").is_file()


def test_a_call_runs_its_seeds_as_a_user_would_and_records_them(tmp_path):
    output, runs = tmp_path / "out" / "smoke.json", tmp_path / "runs"
    call = [
        "--envs",
        "repeat_previous",
        "--algorithms",
        "r_a2c",
        "--seeds",
        "0",
        "--overrides",
        "preset=smoke",
    ]
    call += ["--runs", str(runs), "--output", str(output)]
    result = bench.main(call)
    (row,) = result["rows"]
    assert (row["env"], row["algorithm"], row["seeds"], row["frames"]) == (
        "repeat_previous",
        "r_a2c",
        [0],
        [480],
    )
    assert (runs / "smoke" / "repeat_previous" / "r_a2c" / "seed0" / "final_model.pt").is_file()
    assert result["command"] == "python -m bench.wbu_learning " + " ".join(call)
    shutil.rmtree(runs)  # a later session: the run directory is gone, its record is not
    assert bench.main(call)["cells"] == result["cells"]
    assert not runs.exists()
