"""MicroBattleEnv throughput: env steps per second (battles × steps / s) with random legal actions.

    python -m bench.env_throughput [--maps 3m 5m_vs_6m 3s5z_vs_3s6z 27m_vs_30m] [--num-envs 1 8 64 256 1024]
                                   [--seconds 1.5] [--threads 1] [--no-compiled]

Each (map, num_envs) runs in a fresh interpreter with ``torch.set_num_threads(1)`` (one CPU core),
so its peak resident memory is its own. Two loops are timed, for the eager env and (unless
``--no-compiled``) for ``MicroBattleEnv(compile_battles=True)`` (its compile time reported apart):

* ``env``: what a collector does — ``env.rand_action(td)`` (uniform over the action mask) then
  ``env.step_and_maybe_reset(td)`` (TorchRL's ``step``, ``step_mdp`` and partial ``_reset``);
* ``raw``: the same work without TorchRL's wrapper — ``env.rand_action`` then ``env._step`` and,
  when a battle ended, ``env._reset`` on the ``"_reset"`` mask.

All loops alternate in short repetitions (``--repeats``) and the medians are reported, so that
other processes on a shared machine disturb both alike; their ratio is TorchRL's overhead.
With ``jaxmarl`` installed (``pip install -e ".[smax]"``), JaxMARL's SMAX runs in the same run on
3m, 5m_vs_6m and 3s5z_vs_3s6z at 64 and 1,024 battles (:func:`smax_worker`), each in a fresh
interpreter on one XLA thread, and the MicroBattle / SMAX ratios are reported (eager, compiled, and
compiled without TorchRL's wrapper, as SMAX's timed function has none; targets, on the faster env
loop: ≥ 1 at 64 battles, ≥ 3 at 1,024). Prints a table and writes ``bench/results/env_throughput.json``.
The target of the task: ≥ 20,000 env steps/s at 64 battles on 5m_vs_6m on one core.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

MAPS = ("3m", "5m_vs_6m", "3s5z_vs_3s6z", "27m_vs_30m")
NUM_ENVS = (1, 8, 64, 256, 1024)
TARGET = {"map": "5m_vs_6m", "num_envs": 64, "env_steps_per_s": 20_000}
SMAX_MAPS = ("3m", "5m_vs_6m", "3s5z_vs_3s6z")
SMAX_NUM_ENVS = (64, 1024)
SMAX_TARGET = {64: 1.0, 1024: 3.0}
"""The SMAX comparison (with the ``smax`` extra): MicroBattle ≥ SMAX at 64 battles, ≥ 3× at 1,024."""


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _timed(loop, seconds: float, chunk: int) -> tuple[int, float]:
    steps, start = 0, time.perf_counter()
    while True:
        loop(chunk)
        steps += chunk
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps, elapsed


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else 0.5 * (ordered[middle - 1] + ordered[middle])


def _loops(env):
    """The ``env`` loop (what a collector does) and the ``raw`` loop (the same without TorchRL's wrapper)."""
    state = {"td": env.reset()}

    def env_loop(n: int) -> None:
        td = state["td"]
        for _ in range(n):
            env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    def raw_loop(n: int) -> None:
        td = state["td"]
        for _ in range(n):
            env.rand_action(td)
            out = env._step(td)
            done = out["done"]
            if bool(done.any()):
                env._reset(out.set("_reset", done))
        state["td"] = td

    return env_loop, raw_loop


def worker(map_name: str, num_envs: int, seconds: float, threads: int, repeats: int, compiled: bool) -> dict:
    import torch

    torch.set_num_threads(threads)
    from torchrl_statebelief.envs.microbattle import MicroBattleEnv

    baseline_rss = _peak_rss_mb()
    env = MicroBattleEnv(map_name, num_envs=num_envs, seed=0)
    loops = {"": _loops(env)}
    compile_s = None
    if compiled:
        start = time.perf_counter()
        loops["compiled_"] = _loops(MicroBattleEnv(map_name, num_envs=num_envs, seed=0, compile_battles=True))
        for loop in loops["compiled_"]:
            loop(3)  # the first step and the first partial reset compile
        compile_s = time.perf_counter() - start
    chunk = max(2, min(50, 20_000 // (num_envs * env.n_agents)))
    for env_loop, raw_loop in loops.values():
        env_loop(3)  # warm-up
        raw_loop(3)
    # alternate short repetitions of every loop: a noisy (shared) machine disturbs them alike
    rates = {f"{prefix}{kind}": [] for prefix in loops for kind in ("env", "raw")}
    env_steps = 0
    for _ in range(repeats):
        for prefix, (env_loop, raw_loop) in loops.items():
            steps, elapsed = _timed(env_loop, seconds / repeats, chunk)
            rates[f"{prefix}env"].append(steps * num_envs / elapsed)
            env_steps += steps
            steps, elapsed = _timed(raw_loop, seconds / repeats, chunk)
            rates[f"{prefix}raw"].append(steps * num_envs / elapsed)
    env_rate, raw_rate = _median(rates["env"]), _median(rates["raw"])
    peak = _peak_rss_mb()
    row = {
        "map": map_name,
        "num_envs": num_envs,
        "n_agents": env.n_agents,
        "n_units": env.n_agents + env.n_enemies,
        "env_steps_per_s": round(env_rate, 1),
        "env_steps_per_s_best": round(max(rates["env"]), 1),
        "env_step_ms": round(num_envs / env_rate * 1e3, 4),
        "raw_steps_per_s": round(raw_rate, 1),
        "raw_step_ms": round(num_envs / raw_rate * 1e3, 4),
        "torchrl_overhead_fraction": round(1.0 - env_rate / raw_rate, 3) if raw_rate > 0 else None,
    }
    if compiled:
        row["compiled_env_steps_per_s"] = round(_median(rates["compiled_env"]), 1)
        row["compiled_raw_steps_per_s"] = round(_median(rates["compiled_raw"]), 1)
        row["compiled_speedup"] = round(row["compiled_env_steps_per_s"] / env_rate, 2)
        row["compile_s"] = round(compile_s, 1)
    row.update(
        timed_steps=env_steps,
        peak_rss_mb=round(peak, 1),
        peak_rss_over_import_mb=round(peak - baseline_rss, 1),
        load_average_1min=round(os.getloadavg()[0], 2),
    )
    return row


def smax_worker(map_name: str, num_envs: int, seconds: float, repeats: int) -> dict:
    """JaxMARL's SMAX (``HeuristicEnemySMAX``, its scripted enemies, as MicroBattle's) on one CPU thread:
    ``num_envs`` battles stepped by one jitted, vmapped function (random legal actions drawn inside it,
    auto-reset as JaxMARL does). Compile time is measured apart from the steps."""
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.smax import HeuristicEnemySMAX, map_name_to_scenario

    env = HeuristicEnemySMAX(scenario=map_name_to_scenario(map_name))
    key = jax.random.PRNGKey(0)
    _, state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

    def tick(key, state):
        key, act_key, step_key = jax.random.split(key, 3)
        avail = jax.vmap(env.get_avail_actions)(state)
        agent_keys = jax.random.split(act_key, len(env.agents))
        actions = {
            agent: jax.random.categorical(k, jnp.log(avail[agent].astype(jnp.float32)))
            for agent, k in zip(env.agents, agent_keys, strict=True)
        }
        _, state, _, _, _ = jax.vmap(env.step)(jax.random.split(step_key, num_envs), state, actions)
        return key, state

    step = jax.jit(tick)
    start = time.perf_counter()
    key, state = step(key, state)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - start
    box = {"key": key, "state": state}

    def loop(n: int) -> None:
        key, state = box["key"], box["state"]
        for _ in range(n):
            key, state = step(key, state)
        jax.block_until_ready(state)
        box["key"], box["state"] = key, state

    chunk = max(2, min(50, 20_000 // (num_envs * len(env.agents))))
    loop(3)
    rates = []
    for _ in range(repeats):
        steps, elapsed = _timed(loop, seconds / repeats, chunk)
        rates.append(steps * num_envs / elapsed)
    return {
        "map": map_name,
        "num_envs": num_envs,
        "smax_steps_per_s": round(_median(rates), 1),
        "smax_compile_s": round(compile_s, 2),
        "jax": jax.__version__,
    }


def _smax_rows(args: argparse.Namespace, rows: list[dict], environment: dict, root: Path) -> list[dict]:
    """SMAX beside MicroBattle on the comparison maps and battle counts, with the ratio."""
    compared = []
    for map_name in SMAX_MAPS:
        for num_envs in SMAX_NUM_ENVS:
            ours = next((r for r in rows if r["map"] == map_name and r["num_envs"] == num_envs), None)
            if ours is None:
                continue
            command = [sys.executable, "-m", "bench.env_throughput", "--smax-worker", map_name, str(num_envs)]
            command += ["--seconds", str(args.seconds), "--repeats", str(args.repeats)]
            output = subprocess.run(
                command, capture_output=True, text=True, check=True, env=environment, cwd=root
            ).stdout
            row = json.loads(output.strip().splitlines()[-1])
            smax_rate = row["smax_steps_per_s"]
            row["microbattle_steps_per_s"] = ours["env_steps_per_s"]
            row["microbattle_over_smax"] = round(ours["env_steps_per_s"] / smax_rate, 2)
            line = f"MicroBattle / SMAX {row['microbattle_over_smax']:.2f}"
            if "compiled_env_steps_per_s" in ours:
                row["compiled_over_smax"] = round(ours["compiled_env_steps_per_s"] / smax_rate, 2)
                row["compiled_raw_over_smax"] = round(ours["compiled_raw_steps_per_s"] / smax_rate, 2)
                line += (
                    f", compiled {row['compiled_over_smax']:.2f} "
                    f"(without TorchRL's wrapper {row['compiled_raw_over_smax']:.2f})"
                )
            best = max(row["microbattle_over_smax"], row.get("compiled_over_smax", 0.0))
            row["target"] = SMAX_TARGET[num_envs]
            row["met"] = best >= SMAX_TARGET[num_envs]
            compared.append(row)
            print(
                f"SMAX {map_name:12s} {num_envs:5d} {smax_rate:12,.0f} steps/s "
                f"(compile {row['smax_compile_s']:.1f} s); {line}; target >= {row['target']}: "
                f"{'met' if row['met'] else 'NOT met'}",
                flush=True,
            )
    return compared


def _worker_environment() -> tuple[Path, dict[str, str]]:
    """The repository root and the environment the workers run in (the repository on their path)."""
    root = Path(__file__).resolve().parents[1]
    environment = dict(os.environ)
    environment["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), environment.get("PYTHONPATH")]))
    return root, environment


def _measure(args: argparse.Namespace) -> list[dict]:
    """One row per (map, num_envs), each measured by a worker in a fresh interpreter; printed as they come."""
    root, environment = _worker_environment()
    print(
        f"{'map':12s} {'envs':>5s} {'env steps/s':>12s} {'ms/step':>9s} {'raw steps/s':>12s} {'raw ms':>9s} "
        f"{'TorchRL':>8s} {'best':>10s} {'compiled':>12s} {'speedup':>7s} {'compile s':>9s} {'peak MB':>8s} "
        f"{'+MB':>7s} {'load':>5s}"
    )
    rows = []
    for map_name in args.maps:
        for num_envs in args.num_envs:
            command = [sys.executable, "-m", "bench.env_throughput", "--worker", map_name, str(num_envs)]
            command += ["--seconds", str(args.seconds), "--threads", str(args.threads)]
            command += ["--repeats", str(args.repeats), "--compiled" if args.compiled else "--no-compiled"]
            output = subprocess.run(
                command, capture_output=True, text=True, check=True, env=environment, cwd=root
            ).stdout
            row = json.loads(output.strip().splitlines()[-1])
            rows.append(row)
            compiled = (
                f"{row['compiled_env_steps_per_s']:12,.0f} {row['compiled_speedup']:6.2f}x "
                f"{row['compile_s']:9.1f}"
                if args.compiled
                else f"{'-':>12s} {'-':>7s} {'-':>9s}"
            )
            print(
                f"{row['map']:12s} {row['num_envs']:5d} {row['env_steps_per_s']:12,.0f} "
                f"{row['env_step_ms']:9.3f} {row['raw_steps_per_s']:12,.0f} {row['raw_step_ms']:9.3f} "
                f"{100 * row['torchrl_overhead_fraction']:7.1f}% {row['env_steps_per_s_best']:10,.0f} "
                f"{compiled} {row['peak_rss_mb']:8.1f} {row['peak_rss_over_import_mb']:7.1f} "
                f"{row['load_average_1min']:5.2f}",
                flush=True,
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--maps", nargs="+", default=list(MAPS))
    parser.add_argument("--num-envs", nargs="+", type=int, default=list(NUM_ENVS))
    parser.add_argument("--seconds", type=float, default=2.0, help="time per loop and configuration")
    parser.add_argument(
        "--repeats", type=int, default=5, help="alternating repetitions; the median is reported"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (1 = one CPU core)")
    parser.add_argument(
        "--output", type=Path, default=Path(__file__).parent / "results" / "env_throughput.json"
    )
    parser.add_argument(
        "--compiled",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time MicroBattleEnv(compile_battles=True) in the same worker (compile time apart)",
    )
    parser.add_argument("--worker", nargs=2, metavar=("MAP", "NUM_ENVS"), help=argparse.SUPPRESS)
    parser.add_argument("--smax-worker", nargs=2, metavar=("MAP", "NUM_ENVS"), help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.smax_worker:
        print(
            json.dumps(smax_worker(args.smax_worker[0], int(args.smax_worker[1]), args.seconds, args.repeats))
        )
        return
    if args.worker:
        print(
            json.dumps(
                worker(
                    args.worker[0],
                    int(args.worker[1]),
                    args.seconds,
                    args.threads,
                    args.repeats,
                    args.compiled,
                )
            )
        )
        return

    import torch
    import torchrl

    print(f"MicroBattleEnv throughput, random legal actions, torch.set_num_threads({args.threads})")
    rows = _measure(args)
    target_row = next(
        (r for r in rows if r["map"] == TARGET["map"] and r["num_envs"] == TARGET["num_envs"]), None
    )
    met = None if target_row is None else target_row["env_steps_per_s"] >= TARGET["env_steps_per_s"]
    if target_row is not None:
        print(
            f"target: >= {TARGET['env_steps_per_s']:,} env steps/s at {TARGET['num_envs']} battles on "
            f"{TARGET['map']}: {target_row['env_steps_per_s']:,.0f} -> {'met' if met else 'NOT met'}"
        )
    has_jaxmarl = importlib.util.find_spec("jaxmarl") is not None
    smax = []
    if has_jaxmarl:
        root, environment = _worker_environment()
        smax = _smax_rows(args, rows, environment, root)
    jaxmarl_note = (
        "SMAX (jaxmarl's HeuristicEnemySMAX, jitted and vmapped, one XLA thread) measured in the same run"
        if has_jaxmarl
        else "jaxmarl is not installed (the smax extra): no SMAX measurement on this machine"
    )
    print(jaxmarl_note)
    print(
        "env/raw steps/s: medians of the repetitions; best = the fastest env repetition; TorchRL = share of "
        "the env loop spent in TorchRL's step/step_mdp/maybe_reset around env._step/_reset; compiled = the "
        "env loop with compile_battles=True (speedup over eager; compile s = its first steps); peak MB = the "
        "worker's peak RSS, +MB = over the RSS after imports; load = 1-min load average (other processes "
        "share the cores)"
    )
    report = {
        "benchmark": "MicroBattleEnv env steps per second (battles x steps / s), random legal actions",
        "threads": args.threads,
        "seconds_per_loop": args.seconds,
        "repeats": args.repeats,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'unknown cpu'}",
        "target": {**TARGET, "met": met},
        "jaxmarl": jaxmarl_note,
        "results": rows,
        "smax_comparison": smax,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
