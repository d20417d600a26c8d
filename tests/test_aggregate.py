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
