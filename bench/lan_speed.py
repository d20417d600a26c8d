"""Speed of LAN's update and of the trainer's collection, on one CPU core.

    python -m bench.lan_speed [--repeats 30] [--frames 20000]

* **Update**: one LAN gradient step (loss forward and backward, grad-norm clip, Adam, target
  updater) on 32 episodes of 5m_vs_6m length (70 steps, 5 agents, MicroBattle's 5m_vs_6m
  observation / state / action sizes), drawn from the trainer's episode replay (real MicroBattle
  episodes padded to the episode limit, ``trim=False``). Target: ≤ 100 ms with
  ``torch.set_num_threads(1)``. The same step for QMIX, QPLEX, VDN and IQL gives the ratios. Then the
  same losses on mixed episode lengths at 25 %, 50 % and 100 % real steps (one episode of all 70
  steps in each batch), packed (the default: the real steps only) and, for LAN and QMIX, padded
  (``pack_sequences=False``: every step computed, as before packing). Targets: 25 %-real ≤ 0.4×
  all-real; LAN ≤ 1.1× QMIX.
* **Work**: the floating-point operations of every matrix product of one update (counted at the
  dispatcher), the rate the timed updates reach, one core's best matrix-product rate on the
  update's sizes (:data:`GEMM_SHAPES`), and the floor of a 2M-step run's updates at that rate
  (:func:`run_update_floor_minutes`).
* **Collection**: env steps per second of the trainer's TorchRL collector (LAN's recurrent policy,
  ε-greedy over the legal actions, 16 battles of 3m) and of the bare env with random legal actions.

Wall times are medians over ``--repeats`` (the machine may be shared: the process CPU time is
reported beside them, and the load average before and after). The updates are timed with the
trainer's allocator setting (``reuse_freed_memory``) and, for reference, without it in a child
process. Prints a table and writes ``bench/results/lan_speed.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.objectives import HardUpdate

from torchrl_statebelief.envs.microbattle import MicroBattleEnv
from torchrl_statebelief.experiment.episodes import EpisodeAssembler, EpisodeLayout, EpisodeReplayBuffer
from torchrl_statebelief.keys import PADDING_MASK
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork, make_greedy_policy
from torchrl_statebelief.modules.multi_agent_gru import AGENT_HIDDEN
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer
from torchrl_statebelief.recipes.lan import reuse_freed_memory, td_update

UPDATE_TARGET_MS = 100.0
RUN_FRAMES, UPDATES_PER_EPISODE, BATCH_EPISODES = 2_000_000, 2, 32
"""The thesis's protocol [Thesis Table 3.2], for the compute floor of a whole run."""
GEMM_SHAPES = ((2800, 64, 192), (2800, 168, 128), (11200, 64, 64), (2800, 128, 128))
"""``m × k × n`` matrix products of the update's sizes (a 32-episode batch of 5 agents: GRU gates, LAN's value
embedding, the agent layers), whose best rate is the core's reference."""
LOSSES = ("lan", "qmix", "qplex", "vdn", "iql")
REAL_FRACTIONS = (0.25, 0.5, 1.0)
REPO = Path(__file__).resolve().parents[1]
aten = torch.ops.aten
RESULTS = Path(__file__).parent / "results"


def _episode_batch(map_name: str, batch_size: int, seed: int = 0):
    """32 real episodes of ``map_name`` padded to the episode limit (the trainer's replay layout)."""
    base = MicroBattleEnv(map_name, num_envs=16, seed=seed)
    net = LocalAdvantageNetwork(base.obs_dim, base.n_actions, base.n_agents)
    env = TransformedEnv(base, Compose(InitTracker(), net.make_tensordict_primer()))
    policy, _ = make_greedy_policy(net, env.full_action_spec, n_actions=base.n_actions)
    layout = EpisodeLayout.from_env(env, max_steps=base.episode_limit, exclude=[AGENT_HIDDEN])
    assembler = EpisodeAssembler(layout, num_envs=16)
    buffer = EpisodeReplayBuffer(layout, 256, batch_size=batch_size, trim=False)
    with torch.no_grad():
        td = env.reset()
        while len(buffer) < batch_size:
            rollout = env.rollout(
                base.episode_limit, policy, tensordict=td, auto_reset=False, break_when_any_done=False
            )
            buffer.extend(assembler.extend(rollout))
            td = env.reset()
            assembler.reset()
    return base, buffer.sample()


def _time_updates(losses: dict[str, object], batch, repeats: int) -> dict[str, dict[str, float]]:
    """Median (and quartiles) of one update per loss, the losses taking turns so drift hits all alike."""
    steps = {}
    for name, loss in losses.items():
        optim = torch.optim.Adam(loss.parameters(), lr=5e-4)
        params = [p for group in optim.param_groups for p in group["params"]]
        steps[name] = (loss, optim, HardUpdate(loss, value_network_update_interval=200), params)
    walls = {name: [] for name in losses}
    cpus = {name: [] for name in losses}
    for i in range(repeats + 3):
        for name, (loss, optim, updater, params) in steps.items():
            wall, cpu = time.perf_counter(), time.process_time()
            td_update(loss, optim, updater, params, batch, max_grad_norm=10.0)
            if i >= 3:  # warm-up
                walls[name].append(1000 * (time.perf_counter() - wall))
                cpus[name].append(1000 * (time.process_time() - cpu))
    stats = {}
    for name in losses:
        quartiles = statistics.quantiles(walls[name], n=4)
        stats[name] = {
            "wall_ms_median": statistics.median(walls[name]),
            "wall_ms_q1": quartiles[0],
            "wall_ms_q3": quartiles[2],
            "wall_ms_min": min(walls[name]),
            "cpu_ms_median": statistics.median(cpus[name]),
        }
    return stats


class _MatmulFlops(TorchDispatchMode):
    """Counts the floating-point operations of the matrix products (``2 m k n`` each) run inside it."""

    _PRODUCTS = {aten.mm: 0, aten.addmm: 1, aten._addmm_activation: 1, aten.bmm: 0, aten.baddbmm: 1}

    def __init__(self) -> None:
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        first = self._PRODUCTS.get(func._overloadpacket)
        if first is not None:
            a, b = args[first], args[first + 1]
            self.flops += 2 * a.shape[:-1].numel() * a.shape[-1] * b.shape[-1]
        return func(*args, **(kwargs or {}))


def _update_flops(losses: dict[str, object], batch) -> dict[str, int]:
    """Matrix-product FLOPs of one update (forward, backward, target) per loss; no optimiser step."""
    flops = {}
    for name, loss in losses.items():
        with _MatmulFlops() as counter:
            loss(batch)["loss_td"].backward()
        loss.zero_grad(set_to_none=True)
        flops[name] = counter.flops
    return flops


def _gemm_rate(repeats: int = 200) -> float:
    """The best GFLOP/s of one core on :data:`GEMM_SHAPES` (the reference the updates are compared with)."""
    best = 0.0
    for m, k, n in GEMM_SHAPES:
        a, b = torch.randn(m, k), torch.randn(k, n)
        for _ in range(5):
            a @ b
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = max(best, 2 * m * k * n * repeats / (time.perf_counter() - start) / 1e9)
    return best


def run_update_floor_minutes(update_flops: float, real_steps: int, gflops_per_s: float) -> float:
    """Minutes of a 2M-step run's updates at ``gflops_per_s``, from one update's FLOPs on ``real_steps``.

    A frame brings ``updates per episode / L`` updates of ``batch episodes × L`` real steps each, so the work
    per frame is ``updates per episode × batch episodes`` real steps whatever the episode length ``L``.
    """
    per_real_step = update_flops / real_steps
    return RUN_FRAMES * UPDATES_PER_EPISODE * BATCH_EPISODES * per_real_step / (gflops_per_s * 1e9) / 60


def _compute(losses: dict[str, object], batch, study: dict, updates: dict) -> dict:
    """FLOPs per update, the rate the updates reach, and a 2M-step run's update floor at the core's rate."""
    full = _with_real_fraction(batch, 1.0)
    real_steps = int(batch.get(PADDING_MASK).sum())
    gemm = _gemm_rate()
    sampled, all_real = _update_flops(losses, batch), _update_flops(losses, full)
    return {
        "gemm_gflops_per_s": gemm,
        "update_gflop": {name: flops / 1e9 for name, flops in sampled.items()},
        "update_gflop_all_real": {name: flops / 1e9 for name, flops in all_real.items()},
        "achieved_gflops_per_s": {
            name: sampled[name] / updates[name]["wall_ms_median"] / 1e6 for name in sampled
        },
        "achieved_gflops_per_s_all_real": {
            name: flops / study["1.00"]["update_ms"][name]["wall_ms_median"] / 1e6
            for name, flops in all_real.items()
        },
        "run_update_floor_minutes": {
            name: run_update_floor_minutes(flops, real_steps, gemm) for name, flops in sampled.items()
        },
    }


def _losses(base, *, pack: bool = True, kinds: tuple[str, ...] = LOSSES) -> dict[str, object]:
    n, o, a, s = base.n_agents, base.obs_dim, base.n_actions, base.state_dim
    out = {}
    for kind in kinds:
        if kind == "lan":
            adv = LocalAdvantageNetwork(o, a, n)
            out[kind] = LANLoss(adv, CentralizedValue(adv.hidden_size, o, a, n, s), pack_sequences=pack)
        else:
            agent = LocalAdvantageNetwork(o, a, n, out_key=("agents", "action_value"))
            mixer = make_mixer(kind, n, s, n_actions=a, agent_features=base.agent_state_index)
            out[kind] = ValueDecompositionLoss(agent, mixer, pack_sequences=pack)
    return out


def _with_real_fraction(batch, fraction: float):
    """``batch`` with mixed episode lengths whose real steps are ``fraction`` of all: one episode of the full
    ``T`` steps (which trimming could not cut) and the others evenly spread from 1 step up."""
    episodes, steps = batch.shape
    if fraction >= 1.0:
        lengths = torch.full((episodes,), steps)
    else:
        rest = fraction * episodes * steps - steps
        highest = 2 * rest / (episodes - 1) - 1
        lengths = torch.cat([torch.tensor([steps]), torch.linspace(1, highest, episodes - 1).round().long()])
    out = batch.copy()  # shallow: the episodes keep their shared root / "next" memory
    out.set(PADDING_MASK, torch.arange(steps) < lengths.clamp(1, steps).unsqueeze(-1))
    return out


def _real_fraction_study(base, batch, repeats: int) -> dict:
    """ms/update of every loss (packed) and of LAN and QMIX computing every padded step, at each fraction."""
    packed, padded = _losses(base), _losses(base, pack=False, kinds=("lan", "qmix"))
    study = {}
    for fraction in REAL_FRACTIONS:
        sized = _with_real_fraction(batch, fraction)
        timed = _time_updates({**packed, **{f"{k}_padded": v for k, v in padded.items()}}, sized, repeats)
        study[f"{fraction:.2f}"] = {
            "real_step_fraction": sized.get(PADDING_MASK).float().mean().item(),
            "update_ms": timed,
        }
    return study


def _collection_speed(frames: int, num_envs: int = 16) -> dict[str, float]:
    base = MicroBattleEnv("3m", num_envs=num_envs, seed=0)
    net = LocalAdvantageNetwork(base.obs_dim, base.n_actions, base.n_agents)
    env = TransformedEnv(base, Compose(InitTracker(), net.make_tensordict_primer()))
    policy, egreedy = make_greedy_policy(net, env.full_action_spec, n_actions=base.n_actions)
    layout = EpisodeLayout.from_env(env, max_steps=base.episode_limit, exclude=[AGENT_HIDDEN])
    assembler = EpisodeAssembler(layout, num_envs=num_envs)
    collector = Collector(env, policy, frames_per_batch=8 * num_envs, total_frames=frames)
    start, collected = time.perf_counter(), 0
    for batch in collector:
        collected += batch.numel()
        egreedy.step(batch.numel())
        assembler.extend(batch)
    collector_fps = collected / (time.perf_counter() - start)
    collector.shutdown()
    bare = MicroBattleEnv("3m", num_envs=num_envs, seed=0)
    steps = max(1, frames // num_envs)
    start = time.perf_counter()
    bare.rollout(steps, break_when_any_done=False)
    env_fps = steps * num_envs / (time.perf_counter() - start)
    return {
        "num_envs": num_envs,
        "collector_with_lan_policy_frames_per_s": collector_fps,
        "bare_env_random_actions_frames_per_s": env_fps,
    }


def _reference_updates(args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """The same update timings without ``reuse_freed_memory`` (default glibc malloc), in a child process."""
    with tempfile.TemporaryDirectory() as scratch:
        reference_path = Path(scratch) / "reference.json"
        command = [
            sys.executable,
            "-m",
            "bench.lan_speed",
            "--no-malloc-tuning",
            "--repeats",
            str(args.repeats),
        ]
        command += ["--map", args.map, "--updates-only", str(reference_path)]
        subprocess.run(command, check=True, cwd=REPO)
        return json.loads(reference_path.read_text())


def _update_table(title: str, updates: dict[str, dict[str, float]]) -> list[str]:
    lines = ["", title, "", "| loss | wall ms (median) | CPU ms (median) |", "|---|---|---|"]
    return lines + [
        f"| {name} | {row['wall_ms_median']:.1f} | {row['cpu_ms_median']:.1f} |"
        for name, row in updates.items()
    ]


def _fraction_table(result: dict) -> list[str]:
    study = result["real_step_fractions"]
    names = list(next(iter(study.values()))["update_ms"])
    lines = [
        "",
        "Mixed episode lengths at a given fraction of real steps (one episode of all 70 steps, the others",
        "spread from 1 step up), wall ms (median); `*_padded`: the same loss computing every padded step",
        "(`pack_sequences=False`, the computation before packing):",
        "",
        "| real steps | " + " | ".join(names) + " | LAN / QMIX |",
        "|---|" + "---|" * (len(names) + 1),
    ]
    for fraction, row in study.items():
        cells = " | ".join(f"{row['update_ms'][name]['wall_ms_median']:.1f}" for name in names)
        lines.append(
            f"| {100 * row['real_step_fraction']:.0f}% | {cells} | {result['lan_over_qmix'][fraction]:.2f} |"
        )
    ratios = result["quarter_real_over_all_real"]
    lines += [
        "",
        "25%-real / all-real: " + ", ".join(f"{name} {ratio:.2f}" for name, ratio in ratios.items()) + ".",
    ]
    return lines


def _compute_lines(compute: dict) -> list[str]:
    names = list(compute["update_gflop"])
    lines = [
        "",
        "Matrix-product work of one update (forward, backward and target networks), the rate reached, and",
        "one core's best rate on the update's matrix sizes in this run "
        f"({compute['gemm_gflops_per_s']:.1f} GFLOP/s); the floor is a 2M-step run's updates at that rate",
        f"({UPDATES_PER_EPISODE} updates per episode × {BATCH_EPISODES} episodes: "
        "the work per frame does not depend on the episode length):",
        "",
        "| loss | GFLOP / update (sampled) | GFLOP/s (sampled) | GFLOP / update (all real) "
        "| GFLOP/s (all real) | 2M-step floor (min) |",
        "|---|---|---|---|---|---|",
    ]
    for name in names:
        lines.append(
            f"| {name} | {compute['update_gflop'][name]:.2f} | "
            f"{compute['achieved_gflops_per_s'][name]:.1f} | "
            f"{compute['update_gflop_all_real'][name]:.2f} | "
            f"{compute['achieved_gflops_per_s_all_real'][name]:.1f} | "
            f"{compute['run_update_floor_minutes'][name]:.0f} |"
        )
    return lines


def _markdown(result: dict) -> str:
    machine, batch, collection = result["machine"], result["update_batch"], result["collection"]
    lines = [
        "# LAN speed",
        "",
        f"`{result['command']}` — {machine['cores']} cores, torch {machine['torch']}, 1 thread; load "
        f"average {machine['load_average_before'][0]:.2f} before, {machine['load_average_after'][0]:.2f} "
        "after (shared machine).",
        "",
        f"One gradient update on {batch['episodes']} episodes × {batch['steps']} steps × {batch['agents']} "
        f"agents ({batch['map']} sizes: obs {batch['obs_dim']}, state {batch['state_dim']}, "
        f"{batch['n_actions']} actions); {100 * batch['valid_step_fraction']:.0f}% of the steps are real "
        "(random-policy episodes), the rest padding:",
        "",
        "| loss | wall ms (median) | wall ms (q1–q3) | wall ms (min) | CPU ms (median) |",
        "|---|---|---|---|---|",
    ]
    for name, row in result["update_ms"].items():
        lines.append(
            f"| {name} | {row['wall_ms_median']:.1f} | {row['wall_ms_q1']:.1f}–{row['wall_ms_q3']:.1f} | "
            f"{row['wall_ms_min']:.1f} | {row['cpu_ms_median']:.1f} |"
        )
    lines += _update_table(
        "Without the trainer's allocator setting (`reuse_freed_memory`, default glibc malloc):",
        result["update_ms_without_reuse_freed_memory"],
    )
    lines += _fraction_table(result)
    lines += _compute_lines(result["compute"])
    met = "met" if result["lan_update_meets_target"] else "NOT met"
    lines += [
        "",
        f"On the random-policy episodes LAN / QMIX is {result['lan_over_qmix_wall']:.2f} (wall), "
        f"{result['lan_over_qmix_cpu']:.2f} (CPU); target ≤ {result['update_target_ms']:.0f} ms per LAN "
        f"update: {met}.",
        "",
        f"Collection on 3m, {collection['num_envs']} battles: "
        f"{collection['collector_with_lan_policy_frames_per_s']:.0f} frames/s through the trainer's "
        "collector (LAN policy, ε-greedy, episode assembly); "
        f"{collection['bare_env_random_actions_frames_per_s']:.0f} frames/s for the bare env with random "
        "legal actions.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--map", default="5m_vs_6m")
    parser.add_argument("--output", type=Path, default=RESULTS / "lan_speed.json")
    parser.add_argument("--no-malloc-tuning", action="store_true", help="time without reuse_freed_memory()")
    parser.add_argument("--updates-only", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    tuned = False if args.no_malloc_tuning else reuse_freed_memory()
    load_before = os.getloadavg()

    base, batch = _episode_batch(args.map, 32)
    losses = _losses(base)
    updates = _time_updates(losses, batch, args.repeats)
    if args.updates_only is not None:  # the child process of the reference timing
        args.updates_only.write_text(json.dumps(updates))
        return
    reference = _reference_updates(args)
    study = _real_fraction_study(base, batch, args.repeats)
    compute = _compute(losses, batch, study, updates)
    collection = _collection_speed(args.frames)
    quarter, full = study[f"{REAL_FRACTIONS[0]:.2f}"]["update_ms"], study["1.00"]["update_ms"]

    lan, qmix = updates["lan"], updates["qmix"]
    result = {
        "command": f"python -m bench.lan_speed --repeats {args.repeats} --frames {args.frames} "
        f"--map {args.map}",
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
        "update_batch": {
            "map": args.map,
            "episodes": batch.shape[0],
            "steps": batch.shape[1],
            "valid_step_fraction": batch.get(PADDING_MASK).float().mean().item(),
            "agents": base.n_agents,
            "obs_dim": base.obs_dim,
            "state_dim": base.state_dim,
            "n_actions": base.n_actions,
        },
        "reuse_freed_memory": tuned,
        "update_ms": updates,
        "update_ms_without_reuse_freed_memory": reference,
        "real_step_fractions": study,
        "quarter_real_over_all_real": {
            name: quarter[name]["wall_ms_median"] / full[name]["wall_ms_median"] for name in quarter
        },
        "lan_over_qmix": {
            fraction: row["update_ms"]["lan"]["wall_ms_median"] / row["update_ms"]["qmix"]["wall_ms_median"]
            for fraction, row in study.items()
        },
        "lan_over_qmix_wall": lan["wall_ms_median"] / qmix["wall_ms_median"],
        "lan_over_qmix_cpu": lan["cpu_ms_median"] / qmix["cpu_ms_median"],
        "update_target_ms": UPDATE_TARGET_MS,
        "lan_update_meets_target": lan["wall_ms_median"] <= UPDATE_TARGET_MS,
        "compute": compute,
        "collection": collection,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    markdown = _markdown(result)
    args.output.with_suffix(".md").write_text(markdown)
    print(markdown)


if __name__ == "__main__":
    main()
