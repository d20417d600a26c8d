"""AEMS-SR, AEMS or POMCP on Tag or RobotDelivery POMDP-SR episodes: the evaluation of [Thesis §4.7].

The recipe of ``trainers/plan_state_requests.py``; :func:`evaluate` runs a composed
``plan_state_requests`` config. Run from anywhere (results go to ``runs/plan_state_requests/<timestamp>/``)::

    python trainers/plan_state_requests.py                                  # AEMS-SR, RobotDelivery-3, 0.1 s
    python trainers/plan_state_requests.py domain.name=tag planner=aems budget=0.5 improve_bounds=true
    python trainers/plan_state_requests.py planner=pomcp domain.n_corridors=7 episodes=40 workers=2

The offline bounds are computed once, in this process; ``workers`` processes (forked, one
torch thread each) then run the episodes, each with a fresh planner. Episode ``i`` depends on
``seed`` and ``i`` only (initial state and env samples), so every planner meets the same
episodes. Writes ``episodes.jsonl`` (one line per episode) and ``summary.json`` (return ± s.e.,
expansions per step, error reduction, p99 decision time, the machine's load average).

Set ``OPENBLAS_NUM_THREADS=1`` before NumPy loads (the trainer does): one core per search, and no
BLAS thread stalls in the planners' many small solves.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_statebelief.experiment import (
    RESUME_AUTO,
    SUMMARY_FILENAME,
    progress_bar,
    save_run_config,
    seed_everything,
    write_run_summary,
)
from torchrl_statebelief.planning.evaluation import (
    Evaluation,
    make_bounds,
    make_domain,
    run_episodes,
    summarize,
)


def domain_options(cfg: DictConfig) -> dict[str, Any]:
    """The RobotDelivery options of ``cfg.domain`` (corridors, f, t, e) for :func:`make_domain`."""
    domain = cfg.domain
    return {
        "n_corridors": int(domain.n_corridors),
        "fail": float(domain.get("fail", 0.1)),
        "transfer": float(domain.get("transfer", 0.8)),
        "expected_packages": float(domain.get("expected_packages", 3.0)),
    }


def evaluate(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Runs ``cfg.episodes`` episodes and writes their records and summary under ``run_dir``.

    With ``resume=auto`` (the sweeps of ``configs/experiment/``) a run directory that already holds its
    summary is not evaluated again: its summary is returned, and a re-launched sweep runs the missing cells.
    """
    summary_path = Path(run_dir) / SUMMARY_FILENAME
    if cfg.get("resume") == RESUME_AUTO and summary_path.is_file():
        print(f"RUN_DIR={run_dir}")
        return json.loads(summary_path.read_text())
    save_run_config(cfg, run_dir)
    seed_everything(cfg.seed)
    torch.set_num_threads(1)
    pomdp, default_cost = make_domain(cfg.domain.name, **domain_options(cfg))
    cost = default_cost if cfg.cost is None else float(cfg.cost)
    started = time.perf_counter()
    bounds = None if cfg.planner == "pomcp" else make_bounds(pomdp, cost, upper=cfg.bounds.upper)
    bound_seconds = time.perf_counter() - started
    evaluation = Evaluation(
        pomdp,
        cost,
        cfg.planner,
        bounds,
        float(cfg.budget),
        improve_bounds=bool(cfg.improve_bounds),
        epsilon=float(cfg.epsilon),
        seed=int(cfg.seed),
        max_steps=int(cfg.max_steps),
        pomcp_horizon=int(cfg.pomcp_horizon),
        keep_refinements=bool(cfg.keep_refinements),
        max_expansions=cfg.get("max_expansions"),  # None: time only
    )
    load_before = os.getloadavg()
    with progress_bar(cfg.episodes, desc=f"{cfg.planner} {cfg.domain.name}", unit="episode") as bar:
        results = run_episodes(
            {"run": evaluation},
            [("run", index) for index in range(cfg.episodes)],
            workers=int(cfg.workers),
            on_episode=lambda job, stats: bar.update(),
        )
    episodes = [results["run", index] for index in range(cfg.episodes)]
    records = [{"episode": index, **stats.as_dict()} for index, stats in enumerate(episodes)]
    summary = summarize(episodes)
    summary.update(
        {
            "domain": cfg.domain.name
            if cfg.domain.name == "tag"
            else f"robot_delivery_{cfg.domain.n_corridors}",
            "planner": cfg.planner,
            "budget": float(cfg.budget),
            "max_expansions": evaluation.max_expansions,
            "cost": cost,
            **({} if cfg.domain.name == "tag" else domain_options(cfg)),
            "upper_bound": cfg.bounds.upper,
            "improve_bounds": bool(cfg.improve_bounds),
            "keep_refinements": bool(cfg.keep_refinements),
            "max_steps": int(cfg.max_steps),
            "workers": int(cfg.workers),
            "bound_seconds": bound_seconds,
            "wall_seconds": time.perf_counter() - started,
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "config": OmegaConf.to_container(cfg),
        }
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "episodes.jsonl", "w") as handle:
        for record in records:
            handle.write(json.dumps(record) + "\n")
    write_run_summary(run_dir, summary)
    return summary


def describe(summary: dict[str, Any]) -> str:
    """One line of an evaluation's summary: the planner, the domain, its return and search figures."""
    limit = summary.get("max_expansions")
    budget = f"{summary['budget']} s" + ("" if limit is None else f" or {limit} expansions")
    return (
        f"{summary['planner']} on {summary['domain']} (c = {summary['cost']}, {budget}, "
        f"{summary['upper_bound']}, refine={summary['improve_bounds']}): "
        f"return {summary['return_mean']:.3f} ± {summary['return_se']:.3f} "
        f"over {summary['episodes']} episodes, {summary['expansions_per_step']:.0f} expansions/step, "
        f"ER {100 * summary['error_reduction_mean']:.1f}%, "
        f"p99 decision {1e3 * summary['decision_time_p99']:.1f} ms"
    )
