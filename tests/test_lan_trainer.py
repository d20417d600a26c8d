"""The LAN trainer: every algorithm for a few hundred frames, presets, crash + resume, the doc's snippets."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import pytest
import torch
from conftest import REPO_ROOT, compose_config, run_script

from torchrl_statebelief.experiment import read_scalars
from torchrl_statebelief.recipes import lan

TRAINER = REPO_ROOT / "trainers" / "lan_smac_like.py"
ALGORITHMS = ("lan", "lan_mean", "iql", "vdn", "qmix", "qplex", "iql_no_fog")

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning")


def _config(*overrides):
    return compose_config("lan_smac_like", *overrides)


def test_default_config_and_presets():
    default = _config()
    assert (default.algorithm, default.env.name, default.env.map) == ("lan", "microbattle", "3m")
    paper = _config("preset=paper")
    assert paper.env.num_envs == 1 and paper.collector.total_frames == 2_000_000
    assert (paper.buffer.capacity, paper.buffer.batch_size, paper.optim.updates_per_episode) == (
        5000,
        32,
        2.0,
    )
    assert (paper.optim.target_update_interval, paper.optim.lr, paper.optim.max_grad_norm) == (
        200,
        5e-4,
        10.0,
    )
    assert (paper.exploration.eps_end, paper.exploration.annealing_frames) == (0.05, 50_000)
    assert (paper.eval.every, paper.eval.episodes) == (10_000, 32)
    assert _config("preset=paper", "optim.lr=0.001", "env.map=5m_vs_6m").optim.lr == 0.001  # the CLI wins
    assert _config("env=checkers").env.name == "checkers"
    checkers = _config("env=checkers", "preset=checkers")
    assert (checkers.env.name, checkers.env.num_envs, checkers.collector.total_frames) == (
        "checkers",
        64,
        1_200_000,
    )
    assert (checkers.exploration.annealing_frames, checkers.optim.updates_per_episode) == (600_000, 2.0)
    assert checkers.time_limit_minutes is None


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_every_algorithm_trains_for_a_few_hundred_frames(tmp_path, algorithm):
    summary = lan.train(_config("preset=smoke", f"algorithm={algorithm}"), tmp_path)
    assert summary["frames"] >= 320 and summary["updates"] > 0
    assert 0.0 <= summary["final_win_rate"] <= 1.0
    for produced in (
        "checkpoint.pt",
        "final_model.pt",
        "policy.pt",
        "learning_curves.png",
        "logs/scalars/eval/win_rate.csv",
        "logs/scalars/train/loss_td.csv",
        *(["logs/scalars/train/loss_mixer.csv"] if algorithm == "qplex" else []),
    ):
        assert (tmp_path / produced).is_file(), produced


def test_checkers_trains_without_a_win_rate(tmp_path):
    summary = lan.train(_config("preset=smoke", "env=checkers", "env.max_steps=20"), tmp_path)
    assert summary["updates"] > 0 and "final_win_rate" not in summary
    assert "eval/return" in read_scalars(tmp_path / "logs")


@pytest.mark.parametrize("algorithm", ["lan", "qplex"])
def test_spread_trains_with_its_agent_count_and_radius(tmp_path, algorithm):
    cfg = _config(
        "preset=smoke", "env=spread", "env.n_agents=4", "env.obs_radius=0.5", f"algorithm={algorithm}"
    )
    env = lan.make_base_env(cfg, num_envs=2, seed=0)
    assert (env.n_agents, env.obs_radius, env.max_steps) == (4, 0.5, 25)
    summary = lan.train(cfg, tmp_path)
    assert (
        summary["updates"] > 0 and "final_win_rate" not in summary and summary["final_episode_length"] == 25
    )


def test_the_smax_enemy_ai_reaches_the_env(tmp_path):
    cfg = _config("preset=smoke", "env.enemy_ai=smax")
    assert lan.make_base_env(cfg, num_envs=2, seed=0).map_spec.enemy_ai == "smax"
    summary = lan.train(cfg, tmp_path)
    assert summary["updates"] > 0 and 0.0 <= summary["final_win_rate"] <= 1.0
    with pytest.raises(ValueError, match="enemy_ai"):
        lan.make_base_env(_config("preset=smoke", "env.enemy_ai=blizzard"), num_envs=1, seed=0)


def test_compiled_battles_are_a_config_switch():
    assert not lan.make_base_env(_config("preset=smoke"), num_envs=2, seed=0)._sim.compiled
    compiled = _config("preset=smoke", "env.compile_battles=true")
    assert lan.make_base_env(compiled, num_envs=2, seed=0)._sim.compiled


def test_unknown_algorithm_is_refused(tmp_path):
    with pytest.raises(ValueError, match="iql_no_fog"):
        lan.train(_config("preset=smoke", "algorithm=qtran"), tmp_path)


def _run(cwd, *overrides, expect_rc=0):
    return run_script(TRAINER, cwd, "preset=smoke", *overrides, expect_rc=expect_rc)


def test_a_crashed_run_resumes_in_its_run_directory(tmp_path):
    _run(tmp_path, "crash_at_frames=160", expect_rc=3)
    (run_dir,) = sorted((tmp_path / "runs" / "lan_smac_like").iterdir())
    assert (run_dir / "checkpoint.pt").is_file() and not (run_dir / "final_model.pt").exists()
    before = read_scalars(run_dir / "logs")["eval/win_rate"]
    result = _run(tmp_path, f"resume={run_dir}")
    assert f"RUN_DIR={run_dir}" in result.stdout
    assert re.search(r"SUMMARY .*frames=320 ", result.stdout)
    for other in (tmp_path / "runs" / "lan_smac_like").iterdir():  # Hydra's own directory of the resumed job
        assert other == run_dir or not (other / "logs").exists()
    after = read_scalars(run_dir / "logs")["eval/win_rate"]
    assert after[: len(before)] == before and after[-1][0] == 320
    assert (run_dir / "final_model.pt").is_file()


def test_a_spent_resume_changes_nothing_and_a_longer_budget_continues(tmp_path):
    cut = lan.train(_config("preset=smoke", "time_limit_minutes=0"), tmp_path)
    assert cut["stopped_early"] and cut["frames"] < 320
    assert json.loads((tmp_path / "summary.json").read_text()) == cut
    written = {name: (tmp_path / name).stat().st_mtime_ns for name in ("checkpoint.pt", "final_model.pt")}
    evaluations = read_scalars(tmp_path / "logs")["eval/win_rate"]
    spent = lan.train(_config("preset=smoke", "time_limit_minutes=0", f"resume={tmp_path}"), tmp_path)
    assert spent == cut  # the limit is spent: nothing evaluated, nothing saved
    assert {name: (tmp_path / name).stat().st_mtime_ns for name in written} == written
    assert read_scalars(tmp_path / "logs")["eval/win_rate"] == evaluations
    done = lan.train(_config("preset=smoke", f"resume={tmp_path}"), tmp_path)
    assert done["frames"] == 320 and not done["stopped_early"] and done["updates"] > cut["updates"]
    assert lan.train(_config("preset=smoke", f"resume={tmp_path}"), tmp_path) == done  # the budget is spent


def test_a_resume_with_another_algorithm_is_refused(tmp_path):
    lan.train(_config("preset=smoke", "time_limit_minutes=0"), tmp_path)
    with pytest.raises(ValueError, match=r"algorithm='vdn' \(the run: algorithm='lan'\)"):
        lan.train(_config("preset=smoke", "algorithm=vdn", f"resume={tmp_path}"), tmp_path)
    with pytest.raises(
        ValueError, match=r"env.map='nowhere' \(the run: env.map='3m'\)"
    ):  # before the env exists
        lan.train(_config("preset=smoke", "env.map=nowhere", f"resume={tmp_path}"), tmp_path)


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_docs_pettingzoo_snippet_runs(tmp_path, monkeypatch):
    pytest.importorskip("mpe2")
    monkeypatch.chdir(tmp_path)
    (block,) = re.findall(
        r"```python mpe2\n(.*?)```", (REPO_ROOT / "docs" / "lan.md").read_text(), flags=re.DOTALL
    )
    namespace: dict = {}
    exec(compile(block, "docs/lan.md", "exec"), namespace)
    assert namespace["out"]["loss_td"].ndim == 0 and namespace["loss"].tensor_keys.action_mask is None


def test_docs_python_snippets_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = (REPO_ROOT / "docs" / "lan.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) >= 2
    namespace: dict = {}
    for block in blocks:  # later blocks build on the earlier ones, as a reader would run them
        exec(compile(block, "docs/lan.md", "exec"), namespace)
    assert namespace["out"]["loss_td"].ndim == 0


def test_sigterm_checkpoints_and_exits_cleanly_and_the_run_resumes(tmp_path):
    command = [
        sys.executable,
        str(TRAINER),
        "preset=smoke",
        "collector.total_frames=100000",
        "progress.interval_s=0",
    ]
    job = subprocess.Popen(
        command,
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "CI": "true"},
    )
    for line in job.stderr:  # the first progress line: training has started
        if "frames/s" in line:
            job.send_signal(signal.SIGTERM)
            break
    out, err = job.communicate(timeout=120)
    assert job.returncode == 0, err[-3000:]
    (run_dir,) = sorted((tmp_path / "runs" / "lan_smac_like").iterdir())
    assert "SIGTERM at " in err and f"resume={run_dir}" in err
    assert (run_dir / "checkpoint.pt").is_file() and not (run_dir / "final_model.pt").exists()
    result = _run(tmp_path, "collector.total_frames=480", f"resume={run_dir}")
    assert re.search(r"SUMMARY .*frames=(4[89]\d|[5-9]\d\d) ", result.stdout)
    assert (run_dir / "final_model.pt").is_file()


def test_the_policy_export_loads_into_a_fresh_agent_network(tmp_path):
    cfg = _config("preset=smoke")
    lan.train(cfg, tmp_path)
    agent = lan.make_agent_network(cfg, lan.env_info(lan.make_base_env(cfg, num_envs=1, seed=0)))
    exported = torch.load(tmp_path / lan.POLICY_FILENAME, weights_only=True)
    agent.load_state_dict(exported)  # strict: exactly the agent network's weights
    trained = torch.load(tmp_path / "final_model.pt", weights_only=True)
    online = {k.split(".", 1)[1]: v for k, v in trained.items() if k.startswith("advantage_network_params.")}
    assert online.keys() == exported.keys()  # the trained online weights, not the target copy
    assert all(torch.equal(exported[name], value) for name, value in online.items())


@pytest.mark.parametrize("replay", ["uniform", "prioritized"])
def test_a_run_killed_mid_episode_resumes_exactly(tmp_path, replay):
    """Killed right after its checkpoint at frame 160 (batches of 32 frames on 4 battles: mid-episode),
    resumed in a new process: the battles in flight, the hidden states, the episodes being assembled, the
    target-copy counter, the replay priorities and the evaluation env continue, so the run ends where an
    uninterrupted one does."""
    options = ["buffer.prioritized=true"] if replay == "prioritized" else []
    uninterrupted = lan.train(_config("preset=smoke", *options), tmp_path / "whole")
    _run(tmp_path, "crash_at_frames=160", *options, expect_rc=3)
    (run_dir,) = sorted((tmp_path / "runs" / "lan_smac_like").iterdir())
    checkpoint = torch.load(run_dir / "checkpoint.pt", weights_only=True)["state"]
    assert checkpoint["in_flight"]["assembler"]["partial"], "not mid-episode: pick another crash frame"
    listed = {chunk["name"] for chunk in checkpoint["buffer"]["chunks"]["chunks"]}
    assert listed and listed == {path.name for path in (run_dir / "replay").glob("chunk-*.pt")}
    if replay == "prioritized":
        priorities = checkpoint["buffer"]["priorities"]["priorities"]
        assert len(set(priorities[priorities > 0].tolist())) > 1, "no priority updated before the crash"
    resumed = _run(tmp_path, f"resume={run_dir}", *options)
    assert re.search(rf"episodes={uninterrupted['episodes']} ", resumed.stdout)
    whole = torch.load(tmp_path / "whole" / "final_model.pt", weights_only=True)
    cut = torch.load(run_dir / "final_model.pt", weights_only=True)
    assert whole.keys() == cut.keys() and all(torch.equal(whole[k], cut[k]) for k in whole)
    assert (
        read_scalars(run_dir / "logs")["eval/return"]
        == read_scalars(tmp_path / "whole" / "logs")["eval/return"]
    )


def test_a_resumed_run_continues_its_wandb_run(tmp_path, isolated_wandb):
    _run(tmp_path, "logger=wandb", "crash_at_frames=160", expect_rc=3)
    (run_dir,) = sorted((tmp_path / "runs" / "lan_smac_like").iterdir())
    first = sorted((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(first) == 1
    _run(tmp_path, "logger=wandb", f"resume={run_dir}")
    runs = sorted((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 2 and {path.name for path in runs} == {first[0].name}  # one W&B run id, this dir
    for other in (tmp_path / "runs" / "lan_smac_like").iterdir():
        assert other == run_dir or not (other / "wandb").exists()


def test_two_collector_processes_train_crash_and_resume_with_fresh_battles(tmp_path):
    workers = ("collector.workers=2", "hydra.run.dir=run")
    _run(tmp_path, *workers, "crash_at_frames=160", expect_rc=3)
    run_dir = tmp_path / "run"
    assert (run_dir / "checkpoint.pt").is_file() and not (run_dir / "summary.json").exists()
    result = _run(tmp_path, *workers, f"resume={run_dir}")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == 320 and summary["episodes"] > 0 and summary["updates"] > 0
    assert re.search(r"SUMMARY .*frames=320 ", result.stdout)


def test_collector_processes_follow_the_trained_policy_and_its_epsilon():
    from torchrl_statebelief import keys

    cfg = _config("preset=smoke", "collector.workers=2")
    parts = lan.build(cfg)
    collector = lan.make_collector(cfg, parts, seed=0)
    batches = iter(collector)
    try:
        for eps, greedy_share in ((0.0, lambda share: share == 1.0), (1.0, lambda share: share < 0.8)):
            parts.egreedy.eps.fill_(eps)
            next(batches)  # the batch in flight when eps changed
            batch = next(batches)
            assert batch.shape[:2] == (2, int(cfg.env.num_envs))
            mask = batch.get(keys.AGENT_ACTION_MASK)
            greedy = batch.get(keys.AGENT_ADVANTAGE).masked_fill(~mask, -torch.inf).argmax(-1)
            assert greedy_share((batch.get(keys.AGENT_ACTION) == greedy).float().mean().item()), eps
    finally:
        collector.shutdown()
    with pytest.raises(ValueError, match="collector.workers"):
        lan.collector_workers(_config("preset=smoke", "collector.workers=0"))


def test_lan_mean_is_lan_with_the_zero_mean_advantage_proxy():
    env = lan.make_base_env(_config("preset=smoke"), num_envs=1, seed=0)
    info = lan.env_info(env)
    for algorithm, mean in (("lan", False), ("lan_mean", True)):
        cfg = _config("preset=smoke", f"algorithm={algorithm}")
        loss = lan.make_loss(cfg, lan.make_agent_network(cfg, info), info)
        assert type(loss).__name__ == "LANLoss" and loss.mean_advantage is mean


def test_td_lambda_is_a_config_switch(tmp_path):
    env = lan.make_base_env(_config("preset=smoke"), num_envs=1, seed=0)
    info = lan.env_info(env)
    for override, expected in (("loss.td_lambda=null", None), ("loss.td_lambda=0.6", 0.6)):
        cfg = _config("preset=smoke", "algorithm=qmix", override)
        assert lan.make_loss(cfg, lan.make_agent_network(cfg, info), info).lmbda == expected
    summary = lan.train(_config("preset=smoke", "loss.td_lambda=0.8"), tmp_path)
    assert summary["updates"] > 0
