"""bench.lan_learning: seeds recorded by earlier calls are merged, not lost, when runs/ is gone."""

from __future__ import annotations

import pytest

from bench import lan_learning


@pytest.fixture(scope="module")
def bench():
    return lan_learning


def _row(seed: int, win: float) -> dict:
    return {
        "seed": seed,
        "final_win_rate_32": win,
        "final_win_rate_128": win,
        "train_elapsed_s": 60.0 * (seed + 1),
        "curve": [(0, 0.0), (1000, win)],
        "return_curve": [(0, 1.0), (1000, 10 * win)],
    }


def test_seeds_of_an_earlier_call_are_kept_and_rerun_seeds_replaced(bench):
    overrides = ["env.map=5m_vs_6m", "algorithm=qmix"]
    previous = bench._summarise("x", overrides, [_row(0, 0.5), _row(1, 0.25)], 128)
    seeds = bench.merged_seeds(previous, overrides, [_row(1, 0.75), _row(2, 1.0)])
    assert [(row["seed"], row["final_win_rate_32"]) for row in seeds] == [(0, 0.5), (1, 0.75), (2, 1.0)]
    experiment = bench._summarise("x", overrides, seeds, 128)
    assert experiment["final_win_rate_32"]["median"] == 0.75
    assert experiment["median_curve"] == [(0, 0.0, 0.0, 0.0), (1000, *bench._quartiles([0.5, 0.75, 1.0]))]
    assert experiment["max_train_elapsed_s"] == 180.0


def test_seeds_recorded_with_other_overrides_or_evaluations_are_refused(bench):
    previous = bench._summarise("x", ["env.map=3m", "algorithm=lan"], [_row(0, 0.5)], 128)
    assert [
        row["seed"] for row in bench.merged_seeds(previous, ["algorithm=lan", "env.map=3m"], [_row(1, 0.2)])
    ] == [0, 1]
    longer = ["env.map=3m", "time_limit_minutes=90", "algorithm=lan"]  # a continued run: its limit may differ
    assert [row["seed"] for row in bench.merged_seeds(previous, longer, [_row(1, 0.2)])] == [0, 1]
    with pytest.raises(ValueError, match="--name"):
        bench.merged_seeds(previous, ["env.map=8m", "algorithm=lan"], [_row(1, 0.2)])
    other = {**_row(1, 0.2), "final_win_rate_64": 0.2}
    del other["final_win_rate_128"]
    with pytest.raises(ValueError, match="--final-episodes"):
        bench.merged_seeds(previous, ["env.map=3m", "algorithm=lan"], [other])
    assert [row["seed"] for row in bench.merged_seeds(None, ["env.map=8m"], [_row(1, 0.2)])] == [1]


def test_a_comparison_called_for_some_algorithms_keeps_the_others(bench):
    first = bench.merged_comparison(
        None, "m", ["lan", "iql", "vdn", "qmix"], ["env.map=5m_vs_6m", "seed_x=1"]
    )
    assert (
        list(first["experiments"]) == ["lan", "iql", "vdn", "qmix"] and first["experiments"]["iql"] == "m_iql"
    )
    later = bench.merged_comparison(
        first, "m", ["iql", "vdn"], ["seed_x=1", "env.map=5m_vs_6m"]
    )  # order-free
    assert later["experiments"] == first["experiments"]
    other = bench.merged_comparison(first, "m", ["iql"], ["env.map=3m"])  # other overrides: a new table
    assert other["experiments"] == {"iql": "m_iql"} and other["overrides"] == ["env.map=3m"]


def test_the_comparison_table_gives_the_fastest_and_slowest_seed(bench):
    rows = [
        {**_row(seed, 0.5), "frames": 1000, "best_win_rate_32": 0.5, "final_return": 5.0} for seed in (0, 2)
    ]
    experiment = bench._summarise("m_lan", ["algorithm=lan"], rows, 128)
    result = {
        "command": "c",
        "experiments": {"m_lan": experiment},
        "parameters": [],
        "comparisons": {
            "m": {"overrides": ["env.map=3m", "time_limit_minutes=45"], "experiments": {"lan": "m_lan"}}
        },
    }
    markdown = bench._markdown(result, 128).splitlines()
    (line,) = [line for line in markdown if line.startswith("| lan | 2 |")]
    assert line.endswith("| 1.0–3.0 |")
    assert (
        "## Comparison `m` (overrides: `env.map=3m`)" in markdown
    )  # the last call's time limit is not the seeds'
    assert bench._train_minutes_range(rows[:1]) == "1.0"


def test_the_comparison_curves_line_up_evaluations_of_resumed_runs(bench):
    """A resumed run evaluates a batch off the other's frames: each row takes each run's last evaluation so
    far."""
    lan = {
        "curve": [[0, 0.0], [100, 0.1], [200, 0.2], [300, 0.3]],
        "return_curve": [[0, 1.0], [100, 2.0], [200, 3.0], [300, 4.0]],
    }
    qmix = {"curve": [[0, 0.0], [100, 0.5], [196, 0.6]], "return_curve": [[0, 1.0], [100, 5.0], [196, 6.0]]}
    steps = bench._comparison_steps([lan, qmix])
    assert steps == [0, 100, 196]  # up to the shorter run's end
    assert bench._median_curves([lan], steps)[196] == (0.1, 2.0)
    assert bench._median_curves([qmix, {**qmix, "curve": [[0, 0.0], [150, 0.9]]}], steps)[196] == (0.75, 6.0)


def test_a_time_limited_seed_continues_given_a_longer_limit_and_a_failed_one_does_not_stop_the_others(
    bench, tmp_path
):
    import json
    import sys

    stopped, finished = tmp_path / "seed0", tmp_path / "seed1"
    for run_dir, stopped_early in ((stopped, True), (finished, False)):
        run_dir.mkdir()
        for name in ("checkpoint.pt", "final_model.pt"):
            (run_dir / name).touch()
        (run_dir / "summary.json").write_text(
            json.dumps({"stopped_early": stopped_early, "elapsed_s": 600.0})
        )
    assert bench.seed_command(0, stopped, ["time_limit_minutes=10"]) is None  # the limit it stopped at
    command = bench.seed_command(0, stopped, ["env.map=5m_vs_6m", "time_limit_minutes=30"])
    assert command[2:] == [
        "seed=0",
        f"hydra.run.dir={stopped}",
        "env.map=5m_vs_6m",
        "time_limit_minutes=30",
        f"resume={stopped}",
    ]
    assert bench.seed_command(1, finished, ["time_limit_minutes=30"]) is None  # it ran to its budget
    jobs = [
        (stopped, [sys.executable, "-c", "raise SystemExit(3)"]),
        (finished, [sys.executable, "-c", "pass"]),
    ]
    assert bench.run_jobs(jobs, workers=1, keep_checkpoints=False) == [stopped]
    assert (stopped / "checkpoint.pt").is_file() and not (finished / "checkpoint.pt").is_file()


def test_two_calls_of_one_comparison_both_end_up_in_the_results(bench, tmp_path, monkeypatch):
    import json
    import sys

    output = tmp_path / "lan.json"
    for algorithm in ("lan", "vdn"):
        call = [
            "--name",
            "c",
            "--algorithms",
            algorithm,
            "--seeds",
            "0",
            "--final-episodes",
            "2",
            "--runs",
            str(tmp_path / "runs"),
            "--output",
            str(output),
            "--overrides",
            "preset=smoke",
        ]
        monkeypatch.setattr(sys, "argv", ["bench.lan_learning", *call])
        bench.main()
        result = json.loads(output.read_text())
        assert result["command"] == "python -m bench.lan_learning " + " ".join(call)
    assert result["comparisons"]["c"]["experiments"] == {"lan": "c_lan", "vdn": "c_vdn"}
    assert [row["seed"] for row in result["experiments"]["c_lan"]["seeds"]] == [0]
    assert (
        "Last command: `python -m bench.lan_learning --name c --algorithms vdn"
        in output.with_suffix(".md").read_text()
    )


def test_the_parameter_counts_of_the_modules_are_thesis_table_3_3(bench):
    rows = [row for row in bench._parameter_rows() if "thesis_k" in row]
    assert len(rows) == 14  # every map of the table
    for row in rows:
        counted = {"lan": row["lan_value"], "qplex": row["qplex"], "qmix": row["qmix_pymarl"]}
        assert {key: round(value / 1000) for key, value in counted.items()} == row["thesis_k"], row["map"]
    markdown = "\n".join(bench._parameter_lines(bench._parameter_rows()))
    assert "LAN's value grows 2.0x, QPLEX's mixer 16.6x, QMIX's 9.0x" in markdown
