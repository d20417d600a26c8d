"""A resume keeps the run's settings: only the budget, limits, threads, device and logging may change."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_statebelief.experiment import (
    RESUME_MAY_CHANGE,
    RUN_CONFIG_FILENAME,
    check_resume_config,
    restore_run,
    save_checkpoint,
    save_config,
    save_run_config,
    write_run_summary,
)


def _cfg(**overrides):
    base = {
        "seed": 0,
        "resume": None,
        "time_limit_minutes": 30,
        "collector": {"total_frames": 1000, "steps": 8},
        "logger": {"backends": ["csv"], "wandb": {"mode": "offline"}},
        "wae": {"lr": 1e-3, "hidden": [64, 64]},
    }
    cfg = OmegaConf.create(base)
    for key, value in overrides.items():  # ``a__b`` stands for ``a.b``
        OmegaConf.update(cfg, key.replace("__", "."), value)
    return cfg


def test_the_budget_limits_and_logging_may_change(tmp_path):
    save_run_config(_cfg(), tmp_path)
    resumed = _cfg(
        resume=str(tmp_path),
        time_limit_minutes=300,
        collector__total_frames=5000,
        logger__backends=["csv", "wandb"],
        logger__wandb__mode="disabled",
    )
    assert check_resume_config(resumed, tmp_path) == tmp_path / RUN_CONFIG_FILENAME
    assert {"resume", "time_limit_minutes", "collector.total_frames", "logger", "checkpoint_every"} <= set(
        RESUME_MAY_CHANGE
    )


@pytest.mark.parametrize(
    "key, value", [("wae__lr", 1e-4), ("wae__hidden", [64]), ("collector__steps", 16), ("seed", 1)]
)
def test_any_other_change_is_refused_naming_the_key_and_both_values(tmp_path, key, value):
    save_run_config(_cfg(), tmp_path)
    dotted = key.replace("__", ".")
    before = OmegaConf.select(_cfg(), dotted)
    with pytest.raises(
        ValueError, match=rf"{dotted}={value!r} \(the run: {dotted}={before!r}\)".replace("[", r"\[")
    ):
        check_resume_config(_cfg(**{key: value}), tmp_path)


def test_extra_allowed_keys_and_keys_one_side_lacks(tmp_path):
    save_run_config(_cfg(), tmp_path)
    assert check_resume_config(_cfg(collector__steps=16), tmp_path, may_change=["collector"])
    newer = OmegaConf.merge(_cfg(), {"wae": {"new_option": 1.0}})  # an option added after the run started
    assert check_resume_config(newer, tmp_path)
    older = OmegaConf.create(OmegaConf.to_container(_cfg()))
    del older.wae["hidden"]  # an option removed since
    assert check_resume_config(older, tmp_path)
    with pytest.raises(ValueError, match="wae.lr"):  # a prefix allows its section, not its siblings
        check_resume_config(_cfg(wae__lr=0.5), tmp_path, may_change=["wae.hidden"])


def test_older_runs_compare_with_their_csv_config_and_bare_directories_with_nothing(tmp_path):
    with pytest.warns(UserWarning, match="cannot be compared"):
        assert check_resume_config(_cfg(wae__lr=0.5), tmp_path) is None
    save_config(_cfg(), tmp_path / "logs")
    assert check_resume_config(_cfg(), tmp_path) == tmp_path / "logs" / "config.yaml"
    with pytest.raises(ValueError, match="wae.lr"):
        check_resume_config(_cfg(wae__lr=0.5), tmp_path)
    save_run_config(_cfg(wae__lr=0.5), tmp_path)  # the first start's config wins over the log's
    assert check_resume_config(_cfg(wae__lr=0.5), tmp_path) == tmp_path / RUN_CONFIG_FILENAME


def test_restore_run_loads_the_targets_and_counts_a_start_only_when_training_is_left(tmp_path):
    net = torch.nn.Linear(2, 1)
    save_checkpoint(
        tmp_path / "checkpoint.pt",
        net=net,
        logger={"step": 7},
        counters={"frames": 1000, "elapsed": 90.0, "starts": 2},
    )
    write_run_summary(tmp_path, {"frames": 1000})
    fresh, counters = torch.nn.Linear(2, 1), {"frames": 0, "elapsed": 0.0, "starts": 0, "episodes": 0}
    logger_state, spent = restore_run(
        _cfg(collector__total_frames=5000, time_limit_minutes=None),
        tmp_path / "checkpoint.pt",
        counters,
        net=fresh,
    )
    assert torch.equal(fresh.weight, net.weight) and logger_state == {"step": 7} and spent is None
    assert counters == {"frames": 1000, "elapsed": 90.0, "starts": 3, "episodes": 0}
    counters = {"frames": 0, "elapsed": 0.0, "starts": 0}
    _, spent = restore_run(
        _cfg(collector__total_frames=5000, time_limit_minutes=1.5),
        tmp_path / "checkpoint.pt",
        counters,
        net=fresh,
    )  # 90 s trained: a 1.5-minute limit is spent
    assert spent == {"frames": 1000} and counters["starts"] == 2
