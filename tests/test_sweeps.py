"""Protocol sweeps: a 2 maps × 2 algorithms × 2 seeds smoke sweep through the joblib launcher, interrupted and
re-launched (finished runs skipped, the interrupted one resumed), then aggregated; the launcher configs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REPO_ROOT, compose_config, run_script

from torchrl_statebelief.experiment import RESUME_MAY_CHANGE, read_scalars
from torchrl_statebelief.experiment.aggregate import main as aggregate

TRAINER = REPO_ROOT / "trainers" / "lan_smac_like.py"
SWEEP = ("-m", "+experiment=lan_protocol_smoke", "hydra.launcher.n_jobs=2")
MAPS, ALGORITHMS, SEEDS = ("2s3z", "3m"), ("lan", "qmix"), (0, 1)


def _run_dir(root, algorithm, map_name, seed):
    sweep = root / "runs" / "lan_smac_like" / "lan_protocol_smoke"
    return sweep / f"algorithm={algorithm},env.map={map_name},seed={seed}"


def _final_return(run_dir) -> float:
    return read_scalars(run_dir / "logs")["eval/return"][-1][1]


def test_a_sweep_interrupted_and_relaunched_skips_finished_runs_resumes_the_cut_one_and_aggregates(tmp_path):
    run_script(TRAINER, tmp_path, *SWEEP, "seed=0")  # half the sweep, finished
    finished = [_run_dir(tmp_path, a, m, 0) for a in ALGORITHMS for m in MAPS]
    written = {run: (run / "checkpoint.pt").stat().st_mtime_ns for run in finished}
    cut = _run_dir(tmp_path, "lan", "3m", 1)
    # one run of the other half crashes after its first checkpoint (crash_at_frames does not name the run);
    # a single job runs in the launching process, whose exit status is the crash's
    crash = ("seed=1", "env.map=3m", "algorithm=lan", "crash_at_frames=160", "hydra.launcher.n_jobs=1")
    run_script(TRAINER, tmp_path, *SWEEP, *crash, expect_rc=3)
    assert (cut / "checkpoint.pt").is_file() and not (cut / "summary.json").exists()
    before = read_scalars(cut / "logs")["eval/return"]

    partial = aggregate(
        [str(tmp_path / "runs"), "--out", str(tmp_path / "partial"), "--metric", "eval/return"]
    )
    assert (
        partial["cells"]["3m"]["lan"]["n_finished"] == 1 and partial["cells"]["3m"]["lan"]["n_started"] == 2
    )
    assert [run["run_dir"] for run in partial["unfinished"]] == [str(cut)]

    run_script(TRAINER, tmp_path, *SWEEP)  # the whole sweep again
    assert {run: (run / "checkpoint.pt").stat().st_mtime_ns for run in finished} == written  # skipped
    after = read_scalars(cut / "logs")["eval/return"]
    assert after[: len(before)] == before and after[-1][0] == 320  # resumed, not restarted
    runs = [_run_dir(tmp_path, a, m, s) for a in ALGORITHMS for m in MAPS for s in SEEDS]
    assert all((run / "summary.json").is_file() for run in runs)

    out = tmp_path / "report"
    report = aggregate(
        [str(tmp_path / "runs" / "lan_smac_like"), "--out", str(out), "--metric", "eval/return"]
    )
    for map_name in MAPS:
        for algorithm in ALGORITHMS:
            finals = [_final_return(_run_dir(tmp_path, algorithm, map_name, seed)) for seed in SEEDS]
            cell = report["cells"][map_name][algorithm]
            assert cell["n_finished"] == cell["n_started"] == 2
            assert cell["median"] == pytest.approx(float(np.median(finals)))
    medians = {m: {a: report["cells"][m][a]["median"] for a in ALGORITHMS} for m in MAPS}
    assert sum(report["best_counts"].values()) >= len(MAPS)
    for algorithm in ALGORITHMS:
        expected = sum(medians[m][algorithm] == max(medians[m].values()) for m in MAPS)
        assert report["best_counts"][algorithm] == expected
        iqm = report["iqm"][algorithm]
        assert iqm["n_runs"] == 4 and iqm["low"] <= iqm["iqm"] <= iqm["high"]
    assert not report["unfinished"]
    assert json.loads((out / "aggregate.json").read_text())["cells"] == report["cells"]
    assert (out / "curves.png").stat().st_size > 0 and "| 3m |" in (out / "aggregate.md").read_text()


def _with_hydra(*overrides: str):
    return compose_config("lan_smac_like", *overrides, with_hydra=True)


@pytest.mark.parametrize(
    ("launcher", "target"),
    [("local", "joblib_launcher.JoblibLauncher"), ("slurm", "submitit_launcher.SlurmLauncher")],
)
def test_the_launcher_group_picks_hydras_launcher_plugin(launcher, target):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher" if launcher == "slurm" else "joblib")
    assert _with_hydra(f"launcher={launcher}").hydra.launcher._target_.endswith(target)


def test_a_sweep_is_resumable_and_names_its_runs_by_what_they_compute():
    cfg = _with_hydra("+experiment=lan_protocol_smoke")
    assert cfg.resume == "auto" and cfg.logger.wandb.group == "lan_protocol_smoke"
    smoke = compose_config("lan_smac_like", "preset=smoke")
    assert cfg.collector.total_frames == smoke.collector.total_frames
    assert cfg.hydra.sweep.dir == "runs/lan_smac_like/lan_protocol_smoke"
    excluded = set(cfg.hydra.job.config.override_dirname.exclude_keys)
    assert {"experiment", "launcher", *RESUME_MAY_CHANGE} <= excluded  # what a resume may change names no run
    assert {"logger.wandb.mode", "progress.interval_s"} <= excluded  # Hydra matches whole keys
    assert not excluded & {"env.map", "algorithm", "seed", "preset"}


def test_a_sweep_runs_wandb_run_joins_the_experiments_group_with_its_overrides(tmp_path, isolated_wandb):
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from torchrl_statebelief.experiment import make_logger

    job = ("+experiment=lan_protocol_smoke", "logger=wandb", "env.map=3m", "algorithm=qmix", "seed=1")
    cfg = _with_hydra(*job)
    HydraConfig.instance().set_config(cfg)  # as inside the launched job, whose own config has no hydra node
    task = OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])
    try:
        logger = make_logger(task, log_dir=tmp_path / "run")
        run = logger.loggers[-1].experiment
        assert run.group == "lan_protocol_smoke"
        assert set(job) <= set(run.config["overrides"]) and run.config["algorithm"] == "qmix"
        run.finish()
    finally:
        HydraConfig.instance().cfg = None


def test_a_failing_run_fails_the_sweep_with_its_error_and_the_others_finish(tmp_path):
    result = run_script(TRAINER, tmp_path, *SWEEP, "env.map=3m,nomap", "algorithm=lan", "seed=0", expect_rc=1)
    assert "unknown MicroBattle map 'nomap'" in result.stderr and "env.map=nomap" in result.stderr
    assert (_run_dir(tmp_path, "lan", "3m", 0) / "summary.json").is_file()
    assert not (_run_dir(tmp_path, "lan", "nomap", 0) / "summary.json").exists()


def _grid(cfg) -> dict[str, list[str]]:
    params = cfg.hydra.sweeper.params
    return {key: str(value).split(",") for key, value in params.items() if key != "seed"} | {
        "seed": [str(params.seed)]
    }


def test_the_protocol_experiments_compose_with_their_grids():
    from torchrl_statebelief.envs.microbattle import available_maps
    from torchrl_statebelief.recipes.lan import ALGORITHMS

    full = _with_hydra("+experiment=lan_protocol_full", "launcher=slurm")
    assert full.hydra.launcher._target_.endswith("SlurmLauncher") and full.collector.total_frames == 2_000_000
    grid = _grid(full)
    assert len(grid["env.map"]) == 14 and set(grid["env.map"]) <= set(available_maps())
    assert grid["algorithm"] == ["lan", "qplex", "qmix", "vdn", "iql", "iql_no_fog", "lan_mean"] and grid[
        "seed"
    ] == ["range(10)"]
    local, on_smax = _with_hydra("+experiment=lan_protocol"), _with_hydra("+experiment=lan_protocol_smax")
    for cfg, env in ((local, "microbattle"), (on_smax, "smax")):
        assert (
            cfg.env.name == env and cfg.collector.total_frames == 2_000_000 and cfg.time_limit_minutes is None
        )
        assert (cfg.eval.every, cfg.eval.episodes) == (10_000, 32)
        assert _grid(cfg)["env.map"] == ["2s3z", "3s_vs_5z", "5m_vs_6m", "3s5z_vs_3s6z"]
        assert set(_grid(cfg)["algorithm"]) <= set(ALGORITHMS) and _grid(cfg)["seed"] == ["range(5)"]
    assert on_smax.hydra.sweep.dir == "runs/lan_smac_like/lan_protocol_smax"


def test_the_spread_and_checkers_experiments_compose_with_their_grids():
    spread, checkers = _with_hydra("+experiment=lan_spread"), _with_hydra("+experiment=lan_checkers")
    assert spread.env.name == "spread" and spread.collector.total_frames == 2_000_000
    assert _grid(spread)["env.n_agents"] == ["3", "6", "9"] and _grid(spread)["seed"] == ["range(3)"]
    assert checkers.env.name == "checkers" and checkers.collector.total_frames == 1_200_000  # preset=checkers
    assert _grid(checkers)["algorithm"] == ["lan", "vdn", "qmix"]
    assert spread.model.qmix_hypernet_embed == checkers.model.qmix_hypernet_embed == 64
