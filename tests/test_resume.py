"""A run interrupted after a checkpoint and resumed in a new process ends exactly where an
uninterrupted run ends; the Hydra wiring puts runs under runs/<trainer>/<timestamp>/."""

from __future__ import annotations

import torch
from conftest import REPO_ROOT, run_script

from torchrl_statebelief.experiment import read_scalars

TOY_TRAINER = REPO_ROOT / "tests" / "apps" / "toy_trainer.py"
TOY_CONFIGS = REPO_ROOT / "tests" / "apps" / "configs"


def _train(cwd, *overrides, expect_rc=0):
    return run_script(TOY_TRAINER, cwd, f"--config-dir={TOY_CONFIGS}", *overrides, expect_rc=expect_rc)


def _run_dirs(cwd):
    return sorted((cwd / "runs" / "toy_trainer").iterdir())


def test_interrupted_and_resumed_run_matches_uninterrupted_run(tmp_path):
    full_dir, crash_dir = tmp_path / "full", tmp_path / "crash"
    full_dir.mkdir(), crash_dir.mkdir()
    _train(full_dir, "steps=23")
    _train(crash_dir, "steps=23", "crash_at_step=13", expect_rc=3)
    (interrupted,) = _run_dirs(crash_dir)
    assert not (interrupted / "final_model.pt").exists()
    _train(crash_dir, "steps=23", f"resume={interrupted}")

    (uninterrupted,) = _run_dirs(full_dir)
    expected = torch.load(uninterrupted / "final_model.pt")
    resumed = torch.load(interrupted / "final_model.pt")
    assert expected.keys() == resumed.keys()
    for name in expected:
        assert torch.equal(expected[name], resumed[name]), name
    assert read_scalars(interrupted / "logs") == read_scalars(uninterrupted / "logs")


def test_hydra_output_layout_overrides_and_working_directory(tmp_path):
    result = _train(tmp_path, "steps=3", "lr=0.5", "logger.exp_name=layout")
    (run_dir,) = _run_dirs(tmp_path)
    assert run_dir.parent == tmp_path / "runs" / "toy_trainer"
    assert f"RUN_DIR={run_dir}" in result.stdout
    for produced in (
        "logs/config.yaml",
        "logs/scalars/train/loss.csv",
        "final_model.pt",
        ".hydra/config.yaml",
    ):
        assert (run_dir / produced).is_file(), produced
    saved_config = (run_dir / "logs" / "config.yaml").read_text()
    assert "lr: 0.5" in saved_config and "exp_name: layout" in saved_config
    assert sorted(path.name for path in tmp_path.iterdir()) == ["runs"]


def test_resume_from_a_missing_checkpoint_names_it(tmp_path):
    result = _train(tmp_path, f"resume={tmp_path / 'gone'}", expect_rc=1)
    assert "gone" in result.stderr and "checkpoint.pt" in result.stderr
