from __future__ import annotations

import random
import sys

import numpy as np
import pytest
import torch

from torchrl_statebelief.experiment import is_quiet, plot_learning_curves, progress_bar, seed_everything
from torchrl_statebelief.experiment.config import config_to_dict, resolve_resume_path, run_directory


def test_seed_everything_fixes_every_global_source():
    def draws():
        return random.random(), float(np.random.rand()), float(torch.rand(()))

    seed_everything(5)
    first = draws()
    seed_everything(5)
    assert draws() == first
    seed_everything(6)
    assert draws() != first


@pytest.mark.parametrize("bad", [-1, 2**32, 1.5, "3", True])
def test_seed_everything_rejects_bad_seeds(bad):
    with pytest.raises(ValueError, match="seed"):
        seed_everything(bad)


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


@pytest.mark.parametrize(
    "ci, tty, quiet",
    [("true", True, True), ("1", True, True), ("0", True, False), ("", True, False), ("false", False, True)],
)
def test_is_quiet_in_ci_or_without_a_terminal(monkeypatch, ci, tty, quiet):
    monkeypatch.setenv("CI", ci)
    monkeypatch.setattr(sys, "stderr", _Stream(tty))
    assert is_quiet() is quiet


def test_progress_bar_is_disabled_when_quiet(monkeypatch):
    monkeypatch.setenv("CI", "true")
    assert progress_bar(10).disable


def test_progress_bar_can_be_forced_on(monkeypatch, capsys):
    monkeypatch.setenv("CI", "true")
    with progress_bar(4, desc="frames", disable=False) as bar:
        bar.update(4)
    assert "frames" in capsys.readouterr().err


def test_run_directory_outside_hydra(tmp_path):
    directory = run_directory("demo", root=tmp_path)
    assert directory.is_dir() and directory.parent == tmp_path / "demo"
    with pytest.raises(ValueError, match="trainer name"):
        run_directory()


def test_resolve_resume_path(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    assert resolve_resume_path(tmp_path) == tmp_path / "checkpoint.pt"
    assert resolve_resume_path(tmp_path / "checkpoint.pt") == tmp_path / "checkpoint.pt"
    with pytest.raises(FileNotFoundError, match="elsewhere"):
        resolve_resume_path(tmp_path / "elsewhere")


def test_config_to_dict_resolves_interpolations():
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"a": 2, "nested": {"b": "${a}"}})
    assert config_to_dict(cfg) == {"a": 2, "nested": {"b": 2}}


def test_plot_learning_curves_names_missing_metrics(tmp_path):
    from torchrl.record.loggers import CSVLogger

    logger = CSVLogger("logs", log_dir=str(tmp_path))
    for step in range(5):
        logger.log_scalar("eval/win_rate", step / 4, step=step * 10)
    png = plot_learning_curves(tmp_path / "logs", ["eval/win_rate"], tmp_path / "curve.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(KeyError, match="eval/return"):
        plot_learning_curves(tmp_path / "logs", ["eval/return"], tmp_path / "other.png")
