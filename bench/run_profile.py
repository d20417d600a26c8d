"""Where the wall-clock time of a LAN run goes, and what a 2M-step run would take.

    python -m bench.run_profile [--map 5m_vs_6m] [--frames 40000] [--overrides ...]

Runs the LAN trainer in this process at the thesis's hyper-parameters (``preset=paper``: one battle,
8-frame batches, 2 updates per episode, 32-episode batches, evaluation every 10k steps; checkpoints
as the preset writes them) for ``--frames`` frames and times, by wrapping them, what each part of the
run costs: the env's steps and resets, the policy's inference, storing episodes (assembly and
buffer), sampling batches, the updates, the evaluations, logging and checkpoints; the rest is the
collector's and the loop's own work. Each timed call counts once, for its innermost part (an
evaluation's env steps count as evaluation).

The projection to 2M steps scales each part by what it is proportional to in the profiled segment:
env, inference, storage and the loop per frame, sampling and updates per update (the protocol's
2 per episode, so the episode length matters: random-policy episodes early in a run are short), an
evaluation per 10k frames, a checkpoint per 100k. The profiled segment is the start of a run;
later episodes are longer (fewer updates per frame), so the projection is an upper bound on the
update share. Writes ``bench/results/run_profile.{json,md}``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir

from bench.report import machine_description, write_report
from torchrl_statebelief.envs.microbattle import MicroBattleEnv
from torchrl_statebelief.experiment.episodes import EpisodeAssembler, EpisodeReplayBuffer
from torchrl_statebelief.experiment.run_loop import RunLoop
from torchrl_statebelief.recipes import CONFIG_DIR, lan

OUTPUT = Path(__file__).resolve().parent / "results" / "run_profile.json"
TARGET_FRAMES = 2_000_000
TARGET_MINUTES = 35.0


class Clock:
    """Exclusive wall time per part: a timed call nested in another counts for the inner part only, except
    inside an ``absorbing`` part (an evaluation's env steps and inference count as evaluation)."""

    def __init__(self, absorbing: tuple[str, ...] = ("evaluation", "checkpoint")) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        # the first call of every timed function on every object, summed per part: one-time costs (compiling
        # an env's battles, first allocations)
        self.first: dict[str, float] = defaultdict(float)
        self.absorbing = absorbing
        self._stack: list[list[Any]] = []

    @contextmanager
    def part(self, name: str, *, first: bool = False):
        """Times a call of part ``name``; ``first``: the first call of its function (counted once as well)."""
        if self._stack and self._stack[-1][0] in self.absorbing:
            yield
            return
        entry = [name, time.perf_counter(), 0.0]  # name, start, time of the parts inside
        self._stack.append(entry)
        try:
            yield
        finally:
            self._stack.pop()
            spent = time.perf_counter() - entry[1]
            self.seconds[name] += spent - entry[2]
            if first:
                self.first[name] += spent - entry[2]
            self.calls[name] += 1
            if self._stack:
                self._stack[-1][2] += spent

    def wrap(self, owner: Any, attribute: str, name: str) -> None:
        original: Callable = getattr(owner, attribute)
        seen: set[int] = set()  # per object: every env compiles its own battles on its first step and reset
        per_object = isinstance(owner, type)  # a method wrapped on its class gets the object first

        def timed(*args, **kwargs):
            key = id(args[0]) if per_object and args else 0
            first = key not in seen
            seen.add(key)
            with self.part(name, first=first):
                return original(*args, **kwargs)

        setattr(owner, attribute, timed)


_ORIGINALS: list[tuple[Any, str, Any]] = []


def _instrument(clock: Clock) -> None:
    """Wraps the timed parts (undone by :func:`_uninstrument`)."""
    targets = [
        (MicroBattleEnv, "_step", "env"),
        (MicroBattleEnv, "_reset", "env"),
        (EpisodeAssembler, "extend", "storage"),
        (EpisodeReplayBuffer, "extend", "storage"),
        (EpisodeReplayBuffer, "sample", "sampling"),
        (lan, "td_update", "update"),
        (RunLoop, "evaluate", "evaluation"),
        (RunLoop, "_log_row", "logging"),
        (RunLoop, "checkpoint", "checkpoint"),
    ]
    for owner, attribute, name in targets:
        _ORIGINALS.append((owner, attribute, getattr(owner, attribute)))
        clock.wrap(owner, attribute, name)
    build = lan.build
    _ORIGINALS.append((lan, "build", build))

    def build_with_timed_policy(cfg):
        parts = build(cfg)
        clock.wrap(parts.policy, "forward", "inference")
        return parts

    lan.build = build_with_timed_policy


def _uninstrument() -> None:
    while _ORIGINALS:
        owner, attribute, original = _ORIGINALS.pop()
        setattr(owner, attribute, original)


def _projection(clock: Clock, summary: dict, total_s: float, cfg: Any) -> dict[str, float]:
    """Minutes per part of a :data:`TARGET_FRAMES` run: each part's first call once (it holds the one-time
    costs, e.g. compiling the battles), the rest scaled by what the part is proportional to: frames (env,
    inference, storage, logging, the loop; sampling and updates too, at the segment's updates per frame),
    evaluations (one per ``eval.every`` frames) and checkpoints (one per ``checkpoint_every``)."""
    frames = summary["frames"]
    projected = {}
    for name in ("env", "inference", "storage", "sampling", "update", "logging"):
        once = clock.first.get(name, 0.0)
        projected[name] = once + (clock.seconds[name] - once) * TARGET_FRAMES / frames
    for name, every in (("evaluation", int(cfg.eval.every)), ("checkpoint", int(cfg.checkpoint_every))):
        calls, target_calls = max(clock.calls[name], 1), TARGET_FRAMES / every
        if name in clock.first and calls > 1:
            once = clock.first[name]
            projected[name] = once + (clock.seconds[name] - once) / (calls - 1) * (target_calls - 1)
        else:
            projected[name] = clock.seconds[name] / calls * target_calls
    projected["loop and collector"] = max(total_s - sum(clock.seconds.values()), 0.0) * TARGET_FRAMES / frames
    return {name: seconds / 60 for name, seconds in projected.items()}


SETTINGS = {
    "paper (1 battle, PyMARL's runner)": [],
    "paper with 64 battles collected together": ["env.num_envs=64", "collector.frames_per_batch=512"],
    "paper with compiled battles": ["env.compile_battles=true"],
}
"""The profiled settings: the thesis's protocol as PyMARL runs it, with collection batched over battles
(same updates per episode, buffer, batch, target and evaluation cadence), and with the battle step compiled
(``MicroBattleEnv(compile_battles=True)``; its compilation falls in the first env step and the first
evaluation, which the projection counts once)."""


def _profile(cfg: Any) -> dict[str, Any]:
    clock = Clock()
    _instrument(clock)
    try:
        with tempfile.TemporaryDirectory() as run_dir:
            start = time.perf_counter()
            summary = lan.train(cfg, Path(run_dir))
            total_s = time.perf_counter() - start
    finally:
        _uninstrument()
    projected = _projection(clock, summary, total_s, cfg)
    return {
        "summary": {k: summary[k] for k in ("frames", "updates", "episodes", "elapsed_s")},
        "wall_s": total_s,
        "parts_s": {**clock.seconds, "loop and collector": max(total_s - sum(clock.seconds.values()), 0.0)},
        "calls": dict(clock.calls),
        "first_call_s": dict(clock.first),
        "projected_minutes": projected,
        "projected_total_minutes": sum(projected.values()),
    }


def _table(name: str, overrides: list[str], run: dict[str, Any]) -> list[str]:
    summary, total_s = run["summary"], run["wall_s"]
    lines = [
        "",
        f"## {name}",
        "",
        f"Overrides `{' '.join(overrides)}`: {summary['frames']:,} frames, {summary['updates']:,} updates, "
        f"{summary['episodes']:,} episodes ({summary['frames'] / max(summary['episodes'], 1):.1f} steps "
        "each).",
        "",
        "| part | wall s | share | calls | first call s (counted once) | projected to 2M steps (min) |",
        "|---|---|---|---|---|---|",
    ]
    for part, seconds in sorted(run["parts_s"].items(), key=lambda item: -item[1]):
        calls = f"{run['calls'][part]:,}" if part in run["calls"] else ""
        first = f"{run['first_call_s'][part]:.2f}" if part in run["first_call_s"] else ""
        share = 100 * seconds / total_s
        lines.append(
            f"| {part} | {seconds:.1f} | {share:.0f}% | {calls} | {first} | "
            f"{run['projected_minutes'][part]:.1f} |"
        )
    total = run["projected_total_minutes"]
    verdict = "met" if total <= TARGET_MINUTES else "NOT met"
    lines += [
        f"| **total** | {total_s:.1f} | 100% | | | **{total:.0f}** |",
        "",
        f"Projected 2M-step run: {total:.0f} min (target ≤ {TARGET_MINUTES:.0f} min: {verdict}), at this "
        f"segment's {summary['updates'] / summary['frames']:.3f} updates per frame.",
    ]
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="5m_vs_6m")
    parser.add_argument("--frames", type=int, default=40_000)
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    base = [
        "preset=paper",
        f"env.map={args.map}",
        f"collector.total_frames={args.frames}",
        "progress.interval_s=600",
    ]
    command = f"python -m bench.run_profile --map {args.map} --frames {args.frames}"
    lines = [
        "# Where a LAN run's time goes",
        "",
        f"`{command}`: the LAN trainer at `preset=paper` on MicroBattle {args.map}, from the start of a run; "
        f"{machine_description()}. Each part's wall time is exclusive (see the bench's docstring).",
    ]
    runs = {}
    for name, extra in SETTINGS.items():
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose("lan_smac_like", overrides=[*base, *extra])
        runs[name] = _profile(cfg)
        lines += _table(name, [*base, *extra], runs[name])
    report = {"command": command, "machine": machine_description(), "settings": SETTINGS, "runs": runs}
    print(write_report(args.output, report, lines))


if __name__ == "__main__":
    main()
