from __future__ import annotations

import pytest
import yaml
from omegaconf import OmegaConf
from wandb_records import read_offline_run

from torchrl_statebelief.experiment import make_logger, read_scalars

METRICS = [
    (0, {"train/loss": 1.5, "train/epsilon": 1.0}),
    (100, {"train/loss": 0.75, "train/epsilon": 0.5}),
    (200, {"train/loss": 0.25, "eval/win_rate": 0.5}),
]


def _config(backends, mode="offline"):
    return OmegaConf.create(
        {
            "seed": 3,
            "optim": {"lr": 5e-4, "clip": "${seed}"},
            "logger": {"backends": backends, "project": "tests", "exp_name": None, "wandb": {"mode": mode}},
        }
    )


def test_csv_and_offline_wandb_receive_identical_metrics(tmp_path, isolated_wandb):
    logger = make_logger(_config(["csv", "wandb"]), log_dir=tmp_path / "run")
    for step, metrics in METRICS:
        logger.log_metrics(metrics, step=step)
    logger.log_scalar("eval/return", 12.0, step=200)
    logger.shutdown()

    expected: dict[str, list[tuple[int, float]]] = {}
    for step, metrics in METRICS:
        for name, value in metrics.items():
            expected.setdefault(name, []).append((step, value))
    expected["eval/return"] = [(200, 12.0)]
    assert read_scalars(tmp_path / "run" / "logs") == expected

    run = read_offline_run(tmp_path / "run")
    from_wandb: dict[str, list[tuple[int, float]]] = {}
    for row in run["history"]:
        for name, value in row.items():
            if name.startswith("_") or name.endswith("/step"):
                continue
            step = row[f"{name.rpartition('/')[0]}/step"]
            from_wandb.setdefault(name, []).append((step, value))
    assert from_wandb == expected


def test_full_config_is_saved_next_to_csv_and_logged_as_wandb_config(tmp_path, isolated_wandb):
    logger = make_logger(_config(["csv", "wandb"]), log_dir=tmp_path / "run")
    logger.shutdown()
    saved = yaml.safe_load((tmp_path / "run" / "logs" / "config.yaml").read_text())
    assert saved["optim"] == {"lr": 5e-4, "clip": 3}
    assert saved["logger"]["backends"] == ["csv", "wandb"]
    config = read_offline_run(tmp_path / "run")["config"]
    assert config["optim"] == {"lr": 5e-4, "clip": 3}
    assert config["seed"] == 3


def test_resume_state_continues_the_same_wandb_run(tmp_path, isolated_wandb):
    first = make_logger(_config(["csv", "wandb"]), log_dir=tmp_path / "run")
    first.log_scalar("train/loss", 1.0, step=10)
    state = first.state_dict()
    first.shutdown()
    resumed = make_logger(_config(["csv", "wandb"]), log_dir=tmp_path / "run", state=state)
    resumed.log_scalar("train/loss", 0.5, step=20)
    resumed.shutdown()
    run_files = sorted((tmp_path / "run" / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len({path.name for path in run_files}) == 1 and len(run_files) == 2
    assert read_scalars(tmp_path / "run" / "logs")["train/loss"] == [(10, 1.0), (20, 0.5)]


def test_disabled_wandb_writes_no_run(tmp_path, isolated_wandb):
    logger = make_logger(_config(["csv", "wandb"], mode="disabled"), log_dir=tmp_path / "run")
    logger.log_scalar("train/loss", 1.0, step=0)
    logger.shutdown()
    assert not list((tmp_path / "run").glob("wandb/offline-run-*"))
    assert read_scalars(tmp_path / "run" / "logs")["train/loss"] == [(0, 1.0)]


def test_online_without_credentials_fails_fast_instead_of_prompting(tmp_path, isolated_wandb):
    with pytest.raises(RuntimeError, match="WANDB_API_KEY"):
        make_logger(_config(["wandb"], mode="online"), log_dir=tmp_path / "run")


@pytest.mark.parametrize(
    "logger_cfg, match",
    [
        ({"backends": ["tensorboard"]}, "tensorboard"),
        ({"backends": []}, "non-empty"),
        ({"backends": ["wandb"], "wandb": {"mode": "dryrun"}}, "dryrun"),
    ],
)
def test_bad_logger_config_is_explained(tmp_path, isolated_wandb, logger_cfg, match):
    with pytest.raises(ValueError, match=match):
        make_logger({"logger": logger_cfg}, log_dir=tmp_path)


def test_missing_logger_section_is_named(tmp_path):
    with pytest.raises(KeyError, match="logger"):
        make_logger({"seed": 0}, log_dir=tmp_path)


def test_read_scalars_keeps_the_last_value_of_a_relogged_step(tmp_path):
    logger = make_logger({"logger": {"backends": ["csv"]}}, log_dir=tmp_path)
    for step, value in [(1, 1.0), (2, 2.0), (3, 3.0), (2, 20.0), (3, 30.0), (4, 40.0)]:
        logger.log_scalar("train/loss", value, step=step)
    assert read_scalars(tmp_path / "logs")["train/loss"] == [(1, 1.0), (2, 20.0), (3, 30.0), (4, 40.0)]
