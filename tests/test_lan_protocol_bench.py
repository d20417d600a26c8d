"""bench.lan_protocol: finished runs' records collected without checkpoints or local paths, and aggregated."""

from __future__ import annotations

import json

import pytest
from omegaconf import OmegaConf

from bench import lan_protocol


def _run(root, env, map_name, algorithm, seed, wins, *, finished=True, metric="win_rate"):
    run_dir = root / f"algorithm={algorithm},env.map={map_name},seed={seed}"
    (run_dir / "logs" / "scalars" / "eval").mkdir(parents=True)
    (run_dir / "logs" / "scalars" / "train").mkdir(parents=True)
    config = {"env": {"name": env, "map": map_name}, "algorithm": algorithm, "seed": seed}
    if env == "spread":
        config["env"] = {"name": env, "map": None, "n_agents": 6}
    OmegaConf.save(OmegaConf.create(config), run_dir / "run_config.yaml")
    rows = "".join(f"{10_000 * (i + 1)},{value}\n" for i, value in enumerate(wins))
    (run_dir / "logs" / "scalars" / "eval" / f"{metric}.csv").write_text(rows)
    (run_dir / "logs" / "scalars" / "train" / "loss_td.csv").write_text("10,1.0\n")
    (run_dir / "checkpoint.pt").write_bytes(b"weights")
    summary = {"env": env, "frames": 10_000 * len(wins), "elapsed_s": 1800.0, "stopped_early": not finished}
    (run_dir / "summary.json").write_text(json.dumps({**summary, "run_dir": str(run_dir)}))
    return run_dir


@pytest.fixture
def sweep(tmp_path):
    root = tmp_path / "runs" / "lan_protocol"
    on_smax = tmp_path / "runs" / "lan_protocol_smax"
    for seed, (lan, qplex) in enumerate([(0.5, 0.25), (1.0, 0.5), (0.75, 0.75)]):
        _run(root, "microbattle", "5m_vs_6m", "lan", seed, [0.0, lan])
        _run(root, "microbattle", "5m_vs_6m", "qplex", seed, [0.0, qplex])
    _run(on_smax, "smax", "5m_vs_6m", "lan", 0, [0.25])
    _run(root, "microbattle", "5m_vs_6m", "qmix", 0, [0.1], finished=False)  # cut by its time limit
    _run(tmp_path / "runs" / "lan_spread", "spread", "none", "lan", 0, [-80.0, -40.0], metric="return")
    return root.parent


def test_collect_keeps_finished_runs_records_only_and_no_local_path(sweep, tmp_path):
    records = tmp_path / "records"
    written = lan_protocol.collect([sweep], records)
    assert (
        len(written) == 8
        and not (records / "microbattle" / "algorithm=qmix,env.map=5m_vs_6m,seed=0").exists()
    )
    files = {path.relative_to(records).as_posix() for path in records.rglob("*") if path.is_file()}
    run = "microbattle/algorithm=lan,env.map=5m_vs_6m,seed=0"
    assert {f"{run}/run_config.yaml", f"{run}/summary.json", f"{run}/logs/scalars/eval/win_rate.csv"} <= files
    assert not [name for name in files if name.endswith(".pt") or "/train/" in name]
    assert str(tmp_path) not in "".join((records / name).read_text() for name in files)
    assert lan_protocol.collect([sweep], records) == written  # collecting again replaces the records


def test_the_report_gives_medians_n_per_cell_run_hours_and_the_thesis(sweep, tmp_path):
    records, out = tmp_path / "records", tmp_path / "out"
    lan_protocol.collect([sweep], records)
    result = lan_protocol.report(records, out, reps=50)
    battles = result["protocols"]["smac_like"]["cells"]
    cells = battles["microbattle/5m_vs_6m"]
    assert cells["lan"]["median"] == 0.75 and cells["qplex"]["median"] == 0.5
    assert cells["lan"]["n_finished"] == 3 and battles["smax/5m_vs_6m"]["lan"]["n_finished"] == 1
    assert result["protocols"]["spread"]["cells"]["spread/6"]["lan"]["median"] == -40.0  # the return
    assert result["run_hours"] == pytest.approx(4.0)  # 8 runs of 30 minutes
    markdown = (out / "lan_protocol.md").read_text()
    assert "0.750 (0.625–0.875), n=3/3" in markdown and "4.0 run-hours" in markdown
    assert "LAN 0.77, QPLEX 0.67, QMIX 0.60, IQL 0.30" in markdown and "Final `eval/return`" in markdown
    assert (out / "lan_protocol.png").stat().st_size > 0 and (out / "lan_protocol.spread.png").is_file()
    assert str(tmp_path) not in markdown and "checkers" not in result["protocols"]
