"""experiment.aggregate's statistics: the interquartile mean by hand, the stratified bootstrap's interval,
and (when the analysis extra is installed) both against rliable's."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_statebelief.experiment.aggregate import interquartile_mean, stratified_bootstrap_interval


def test_the_interquartile_mean_cuts_a_quarter_of_the_runs_at_each_end():
    assert interquartile_mean(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])) == 3.5  # 2, 3, 4, 5
    assert interquartile_mean(np.array([1.0, 9.0, 2.0])) == 4.0  # int(0.75) = 0 cut: the plain mean
    assert interquartile_mean(np.arange(10.0)) == pytest.approx(np.mean([2, 3, 4, 5, 6, 7]))


def test_the_stratified_bootstrap_resamples_within_each_task():
    # a task whose runs all score 1 and one whose runs all score 0: every resample keeps 3 ones and 2 zeros
    tasks = {"a": [1.0, 1.0, 1.0], "b": [0.0, 0.0]}
    low, high = stratified_bootstrap_interval(tasks, statistic=np.mean, reps=200)
    assert low == high == pytest.approx(0.6)
    with pytest.raises(ValueError, match="at least one score"):
        stratified_bootstrap_interval({"a": []})


def test_iqm_and_its_interval_match_rliable():
    rly = pytest.importorskip("rliable.library", reason="the analysis extra (rliable) is not installed")
    from rliable import metrics

    scores = np.random.default_rng(1).uniform(0, 1, (10, 4)) ** 2  # 10 runs x 4 tasks
    assert interquartile_mean(scores.ravel()) == pytest.approx(metrics.aggregate_iqm(scores))
    low, high = stratified_bootstrap_interval({task: scores[:, task] for task in range(4)}, reps=20_000)
    _, interval = rly.get_interval_estimates(
        {"run": scores}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=20_000
    )
    assert (low, high) == pytest.approx(tuple(interval["run"].ravel()), abs=0.01)


def _run(root, name, *, task, algorithm, seed, curve, summary=None, extra=None):
    import json

    run = root / name
    (run / "logs" / "scalars" / "eval").mkdir(parents=True)
    config = {"env": {"map": task, **(extra or {})}, "algorithm": algorithm, "seed": seed}
    (run / "run_config.yaml").write_text(json.dumps(config))  # JSON is YAML
    (run / "logs" / "scalars" / "eval" / "return.csv").write_text("".join(f"{s},{v}\n" for s, v in curve))
    if summary is not None:
        (run / "summary.json").write_text(json.dumps(summary))
    return run


def test_cut_runs_are_unfinished_and_stop_counting_in_the_curves_where_they_stopped(tmp_path):
    from torchrl_statebelief.experiment.aggregate import _band, aggregate_runs, find_runs, load_run

    done, cut = {"stopped_early": False}, {"stopped_early": True}  # cut: stopped by its time limit
    _run(tmp_path, "a0", task="3m", algorithm="lan", seed=0, curve=[(0, 0.0), (200, 0.9)], summary=done)
    _run(tmp_path, "a1", task="3m", algorithm="lan", seed=1, curve=[(0, 0.0), (100, 0.2)], summary=cut)
    _run(tmp_path, "a2", task="3m", algorithm="lan", seed=2, curve=[(0, 0.0), (100, 0.4)])  # still running
    _run(tmp_path, "b0", task="3m", algorithm="qmix", seed=0, curve=[(0, 0.0), (200, 0.5)], summary=done)
    _run(tmp_path, "c0", task="8m", algorithm="qmix", seed=0, curve=[(0, 0.0), (200, 0.7)], summary=done)
    keys = {"metric": "eval/return", "task_key": "env.map", "algorithm_key": "algorithm", "seed_key": "seed"}
    records = [load_run(run, **keys) for run in find_runs([tmp_path])]
    report = aggregate_runs(records, reps=100)
    assert report["cells"]["3m"]["lan"] | {"finals": None} == {
        "n_finished": 1, "n_started": 3, "finals": None, "median": 0.9, "q1": 0.9, "q3": 0.9,
    }  # fmt: skip
    assert sorted(run["run_dir"].rsplit("/", 1)[-1] for run in report["unfinished"]) == ["a1", "a2"]
    # 8m has no lan run: only 3m is compared, where lan's median 0.9 beats qmix's 0.5
    assert report["best_counts"] == {"lan": 1, "qmix": 0}
    assert "low" not in report["iqm"]["lan"]  # one run per task: no interval
    lan = [r for r in records if r.algorithm == "lan"]
    band = _band(lan, [100, 200], np.random.default_rng(0), reps=50)
    assert band[0, 0] == pytest.approx(np.mean([0.0, 0.2, 0.4]))  # all three reached step 100
    assert band[1, 0] == pytest.approx(0.9)  # only the finished run reached 200


def test_a_metric_no_run_logged_is_refused_and_absent_task_keys_are_left_out(tmp_path):
    from torchrl_statebelief.experiment.aggregate import load_run, main

    noisy = _run(tmp_path, "n", task="SI", algorithm="wbu", seed=0, curve=[(0, 1.0)], extra={"noisy": True})
    plain = _run(tmp_path, "p", task="RP", algorithm="wbu", seed=0, curve=[(0, 1.0)])
    keys = {"metric": "eval/return", "algorithm_key": "algorithm", "seed_key": "seed"}
    assert load_run(noisy, task_key=["env.map", "env.noisy"], **keys).task == "SI/True"
    assert load_run(plain, task_key=["env.map", "env.noisy"], **keys).task == "RP"
    with pytest.raises(KeyError, match="env.name"):
        load_run(plain, task_key="env.name", **keys)
    with pytest.raises(KeyError, match="none of the 2 runs logged 'eval/win_rate'"):
        main([str(tmp_path), "--out", str(tmp_path / "out")])
