"""The shared run loop: its cadence of logs, evaluations and checkpoints, the time limit, resume counters."""

from __future__ import annotations

import os
import signal

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_statebelief.experiment import load_checkpoint, make_logger, read_scalars
from torchrl_statebelief.experiment.progress import ProgressLines
from torchrl_statebelief.experiment.run_loop import (
    RunLoop,
    RunSchedule,
    ScalarMeans,
    initial_counters,
    restart_seed,
    start_or_resume,
)


class _Batches:
    """``n`` batches of ``size`` frames; records whether it was shut down."""

    def __init__(self, n: int, size: int) -> None:
        self.n, self.size, self.closed = n, size, False

    def __iter__(self):
        for index in range(self.n):
            yield torch.full((self.size,), float(index))

    def shutdown(self) -> None:
        self.closed = True


def _loop(tmp_path, schedule, batches, counters, evaluations):
    def evaluate():
        evaluations.append(counters["frames"])
        return {"return": float(counters["frames"])}

    def process_batch(batch, scalars):
        counters["updates"] += 1
        scalars.add("train/batch_mean", float(batch.mean()))

    return RunLoop(
        batches,
        schedule=schedule,
        counters=counters,
        logger=make_logger({"logger": {"backends": ["csv"]}}, log_dir=tmp_path),
        run_dir=tmp_path,
        process_batch=process_batch,
        evaluate=evaluate,
        checkpoint_state={"net": torch.nn.Linear(1, 1)},
        log_extras=lambda: {"train/updates": counters["updates"]},
    )


def test_cadence_of_logs_evaluations_and_checkpoints(tmp_path):
    schedule = RunSchedule(total_frames=100, log_every=20, eval_every=30, checkpoint_every=50)
    counters, evaluations = initial_counters(schedule, updates=0), []
    batches = _Batches(n=50, size=10)
    loop = _loop(tmp_path, schedule, batches, counters, evaluations)
    assert loop.run() is False
    assert counters["frames"] == 100 and counters["updates"] == 10 and batches.closed
    assert evaluations == [0, 30, 60, 90, 100]  # the start, every 30 frames, the end
    logged = read_scalars(tmp_path / "logs")
    assert [step for step, _ in logged["train/updates"]] == [10, 30, 50, 70, 90]
    assert [value for _, value in logged["train/batch_mean"]] == [
        0.0,
        1.5,
        3.5,
        5.5,
        7.5,
    ]  # means between rows
    assert [step for step, _ in logged["eval/return"]] == evaluations
    saved = load_checkpoint(tmp_path / "checkpoint.pt", net=torch.nn.Linear(1, 1))
    assert saved["counters"]["frames"] == 100 and saved["counters"]["next_checkpoint"] == 150


def test_time_limit_stops_after_the_first_batch(tmp_path):
    schedule = RunSchedule(
        total_frames=100, log_every=20, eval_every=1000, checkpoint_every=1000, time_limit_minutes=0.0
    )
    counters, evaluations = initial_counters(schedule, updates=0), []
    assert _loop(tmp_path, schedule, _Batches(n=50, size=10), counters, evaluations).run() is True
    assert counters["frames"] == 10 and evaluations == [0, 10]
    assert (tmp_path / "checkpoint.pt").is_file()


def test_resume_restores_counters_and_seeds_envs_apart(tmp_path):
    schedule = RunSchedule(total_frames=40, log_every=20, eval_every=1000, checkpoint_every=20)
    counters, evaluations = initial_counters(schedule, updates=0), []
    cfg = {"collector": {"total_frames": 80}, "time_limit_minutes": None, "seed": 0}
    assert not start_or_resume(cfg, tmp_path, None, counters).resumed
    _loop(tmp_path, schedule, _Batches(n=4, size=10), counters, evaluations).run()
    again = initial_counters(schedule, updates=0)
    start = start_or_resume(
        cfg, tmp_path / "elsewhere", tmp_path / "checkpoint.pt", again, net=torch.nn.Linear(1, 1)
    )
    assert start.resumed and start.run_dir == tmp_path and start.spent is None
    assert again["frames"] == 40 and again["updates"] == 4 and again["starts"] == 1
    assert restart_seed(3, again) != restart_seed(3, counters) == 3


def test_scalar_means_weigh_and_skip_non_scalars():
    means = ScalarMeans()
    means.add("a", 1.0, weight=3)
    means.add("a", 5.0)
    means.add_all("loss", {"x": torch.tensor(2.0), "per_agent": torch.ones(3), "y": 4})
    assert means.pop() == {"a": pytest.approx(2.0), "loss/x": 2.0, "loss/y": 4.0}
    assert means.pop() == {}


def test_off_a_terminal_the_loop_prints_progress_lines(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CI", "true")  # is_quiet(): no bar, lines instead
    schedule = RunSchedule(
        total_frames=30, log_every=10, eval_every=10, checkpoint_every=100, progress_interval_s=0.0
    )
    counters, evaluations = initial_counters(schedule, updates=0), []
    loop = _loop(tmp_path, schedule, _Batches(n=3, size=10), counters, evaluations)
    loop.progress_postfix = lambda last: {"ret": f"{last['return']:.1f}"}
    loop.run()
    lines = [line for line in capsys.readouterr().err.splitlines() if "frames/s" in line]
    assert len(lines) == 3
    assert lines[0].startswith("10/30 frames (33.3%), ") and ", ret 10.0, ETA " in lines[0]
    assert lines[-1].startswith("30/30 frames (100.0%)")


def test_progress_interval_comes_from_the_config():
    cfg = OmegaConf.create(
        {
            "collector": {"total_frames": 10},
            "log_every": 1,
            "eval": {"every": 1},
            "checkpoint_every": 1,
            "progress": {"interval_s": 5},
        }
    )
    assert RunSchedule.from_config(cfg).progress_interval_s == 5.0
    cfg.pop("progress")
    assert RunSchedule.from_config(cfg).progress_interval_s == 30.0
    with pytest.raises(ValueError, match="progress.interval_s"):
        ProgressLines(10, interval_s=-1)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGUSR1"])
def test_a_preemption_signal_checkpoints_after_the_batch_and_stops(tmp_path, name):
    schedule = RunSchedule(total_frames=100, log_every=10, eval_every=1000, checkpoint_every=1000)
    counters, evaluations = initial_counters(schedule, updates=0), []
    loop = _loop(tmp_path, schedule, _Batches(n=10, size=10), counters, evaluations)
    process_batch = loop.process_batch

    def preempted_during_the_third_batch(batch, scalars):
        process_batch(batch, scalars)
        if counters["updates"] == 3:
            os.kill(os.getpid(), getattr(signal, name))

    loop.process_batch = preempted_during_the_third_batch
    before = signal.getsignal(signal.SIGTERM)
    assert loop.run() is True and loop.preempted_by == name
    assert counters["frames"] == 30 and evaluations == [0]  # no final evaluation
    saved = load_checkpoint(tmp_path / "checkpoint.pt", net=torch.nn.Linear(1, 1))
    assert saved["counters"]["frames"] == 30
    assert signal.getsignal(signal.SIGTERM) is before  # the handlers are the caller's again
