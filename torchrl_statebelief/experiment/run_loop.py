"""One training loop for every recipe: collect → store → update → evaluate → log → checkpoint.

A recipe builds its networks, losses, envs and collector, then hands the loop three callables:
``process_batch`` (store the batch and make the updates it buys), ``evaluate`` (greedy episodes,
returns named scalars) and the state a checkpoint holds. :class:`RunLoop` owns the cadence of
everything else, the same for LAN and WBU: the frame budget, log rows every ``log_every`` frames,
evaluations every ``eval.every`` frames, atomic checkpoints every ``checkpoint_every`` frames, the
time limit, the progress bar, and the tests' crash hook. :func:`start_or_resume` and
:func:`finish_run` are the two ends of a run around it.

Examples:
    >>> import tempfile, torch
    >>> from torchrl_statebelief.experiment import make_logger
    >>> from torchrl_statebelief.experiment.run_loop import RunLoop, RunSchedule, initial_counters
    >>> run_dir = tempfile.mkdtemp()
    >>> schedule = RunSchedule(total_frames=30, log_every=10, eval_every=20, checkpoint_every=100)
    >>> counters = initial_counters(schedule, updates=0)
    >>> net = torch.nn.Linear(2, 1)
    >>> def process_batch(batch, scalars):
    ...     counters["updates"] += 1
    ...     scalars.add("train/loss", float(batch.sum()))
    >>> loop = RunLoop(
    ...     [torch.ones(10)] * 5,
    ...     schedule=schedule,
    ...     counters=counters,
    ...     logger=make_logger({"logger": {"backends": ["csv"]}}, log_dir=run_dir),
    ...     run_dir=run_dir,
    ...     process_batch=process_batch,
    ...     evaluate=lambda: {"return": 1.0},
    ...     checkpoint_state={"net": net},
    ... )
    >>> loop.run(), counters["frames"], counters["updates"]
    (False, 30, 3)
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from torchrl_statebelief.experiment.checkpoint import global_rng_state, save_checkpoint, set_global_rng_state
from torchrl_statebelief.experiment.config import CHECKPOINT_FILENAME
from torchrl_statebelief.experiment.loggers import read_scalars
from torchrl_statebelief.experiment.plots import plot_learning_curves
from torchrl_statebelief.experiment.progress import ProgressLines, is_quiet, progress_bar
from torchrl_statebelief.experiment.resume import restore_run, save_run_config
from torchrl_statebelief.experiment.run_summary import write_run_summary

__all__ = [
    "CRASH_EXIT_CODE",
    "EnvState",
    "InFlight",
    "PREEMPTION_SIGNALS",
    "RunLoop",
    "RunSchedule",
    "RunStart",
    "ScalarMeans",
    "finish_preempted_run",
    "saves_episodes",
    "finish_run",
    "initial_counters",
    "plot_run_curves",
    "restart_seed",
    "start_or_resume",
]

CRASH_EXIT_CODE = 3
"""Exit status of the tests' crash hook (``crash_at_frames``): a crash right after a checkpoint."""

PREEMPTION_SIGNALS = ("SIGTERM", "SIGUSR1")
"""The signals with which clusters pre-empt a job: the loop checkpoints at the end of the batch and stops."""

_RESTART_SEED_STRIDE = 7919


class _StopRequest:
    """The pre-emption signal received while the loop runs, if any."""

    def __init__(self) -> None:
        self.signal: str | None = None


@contextlib.contextmanager
def _preemption_handlers() -> Iterator[_StopRequest]:
    """Handlers of SIGTERM / SIGUSR1 that only note the signal (main thread only); the old ones come back."""
    request = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    previous = {}
    for name in PREEMPTION_SIGNALS:
        number = getattr(signal, name, None)
        if number is not None:
            previous[number] = signal.signal(
                number, lambda sig, frame: setattr(request, "signal", signal.Signals(sig).name)
            )
    try:
        yield request
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


class ScalarMeans:
    """Weighted means of the scalars added between two log rows.

    Examples:
        >>> means = ScalarMeans()
        >>> means.add("train/return", 1.0, weight=3)
        >>> means.add("train/return", 5.0)
        >>> means.add_all("a2c", {"loss": torch.tensor(2.0), "per_step": torch.ones(4)})
        >>> means.pop()
        {'train/return': 2.0, 'a2c/loss': 2.0}
        >>> means.pop()
        {}
    """

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._weights: dict[str, int] = {}

    def add(self, name: str, value: float, weight: int = 1) -> None:
        """Adds ``value`` under ``name``, counted ``weight`` times."""
        self._sums[name] = self._sums.get(name, 0.0) + float(value) * weight
        self._weights[name] = self._weights.get(name, 0) + weight

    def add_all(self, prefix: str, values: Mapping[str, Any]) -> None:
        """Adds every scalar of ``values`` (a dict or a tensordict of losses) as ``<prefix>/<name>``.

        Tensors with more than one element are skipped.
        """
        for name, value in values.items():
            if isinstance(value, torch.Tensor) and value.numel() != 1:
                continue
            self.add(f"{prefix}/{name}", float(value))

    def pop(self) -> dict[str, float]:
        """The means since the last call, and a fresh start."""
        row = {name: self._sums[name] / self._weights[name] for name in self._sums if self._weights[name]}
        self._sums, self._weights = {}, {}
        return row


@dataclass(frozen=True)
class RunSchedule:
    """The cadence of a run, in collected frames (and minutes for the time limit).

    Args:
        total_frames: the frame budget.
        log_every: a log row at least every ``log_every`` frames.
        eval_every: a greedy evaluation every ``eval_every`` frames (and at the start and end).
        checkpoint_every: an atomic checkpoint every ``checkpoint_every`` frames (and at the end).
        time_limit_minutes: stop (with a checkpoint) after this much training time; ``None``: no limit.
        crash_at_frames: the tests' hook: exit with :data:`CRASH_EXIT_CODE` right after the first
            checkpoint at or past this frame; ``None`` in real runs.
        progress_interval_s: off a terminal (where the progress bar is hidden), seconds between two
            progress lines on stderr (:class:`~torchrl_statebelief.experiment.progress.ProgressLines`).
    """

    total_frames: int
    log_every: int
    eval_every: int
    checkpoint_every: int
    time_limit_minutes: float | None = None
    crash_at_frames: int | None = None
    progress_interval_s: float = 30.0

    @classmethod
    def from_config(cls, cfg: Any) -> RunSchedule:
        """The schedule of a trainer config (``collector.total_frames``, ``log_every``, ``eval.every``, …)."""
        time_limit, crash_at = cfg.get("time_limit_minutes"), cfg.get("crash_at_frames")
        progress = cfg.get("progress") or {}
        return cls(
            total_frames=int(cfg.collector.total_frames),
            log_every=int(cfg.log_every),
            eval_every=int(cfg.eval.every),
            checkpoint_every=int(cfg.checkpoint_every),
            time_limit_minutes=None if time_limit is None else float(time_limit),
            crash_at_frames=None if crash_at is None else int(crash_at),
            progress_interval_s=float(progress.get("interval_s", 30.0)),
        )


def initial_counters(schedule: RunSchedule, **extra: Any) -> dict[str, Any]:
    """The counters a run starts with (the loop's own plus a recipe's ``extra``); checkpoints hold them."""
    return {
        "frames": 0,
        "next_eval": 0,
        "next_log": 0,
        "next_checkpoint": schedule.checkpoint_every,
        "elapsed": 0.0,
        "starts": 0,
        **extra,
    }


def restart_seed(seed: int, counters: Mapping[str, Any]) -> int:
    """The env seed of a resumed run's ``counters["starts"]``-th start: apart from every earlier start's.

    The episodes in flight at a checkpoint are not saved: a resumed run's envs start afresh.
    """
    return int(seed) + _RESTART_SEED_STRIDE * int(counters["starts"])


class InFlight:
    """The collection in flight at a checkpoint, so that a resumed run continues it step for step.

    It holds the collector's carrier (the next step's input: observations, hidden states, previous
    actions, ``is_init``), the collector's trajectory ids, the base env's state (its
    ``state_dict()``: the battles themselves, for an env that saves them, e.g. ``MicroBattleEnv``) and
    the episodes an assembler is still putting together. Give it to the checkpoint like any target;
    after a resume, build the collector and call :meth:`attach`, which applies the loaded state.
    :meth:`attach` also puts back the global RNG streams as they were at the checkpoint (building a
    collector draws from them). A checkpoint written before this state existed resumes as before
    (``optional_in_checkpoint``): :meth:`attach` then returns ``False`` and the envs start afresh.

    Args:
        assembler: an :class:`~torchrl_statebelief.experiment.episodes.EpisodeAssembler` fed by the
            collector, or ``None``.
    """

    optional_in_checkpoint = True

    def __init__(self, assembler: Any | None = None) -> None:
        self.assembler = assembler
        self.collector: Any | None = None
        self._loaded: dict[str, Any] | None = None

    @property
    def pending(self) -> bool:
        """Whether a loaded state waits for :meth:`attach`."""
        return self._loaded is not None

    def state_dict(self) -> dict[str, Any]:
        """The collection in flight; empty when the base env cannot save its episodes (they then restart)."""
        if self.collector is None:
            raise RuntimeError(
                "InFlight.state_dict(): attach the collector first (InFlight.attach(collector))."
            )
        if not hasattr(self.collector, "_carrier"):  # a multi-process collector: the envs live in its workers
            return {}
        if not saves_episodes(_base_env(self.collector.env)):
            return {}
        carrier = self.collector._carrier  # TorchRL's persistent step input (no public accessor)
        return {
            "carrier": carrier.to_dict(),
            "carrier_batch_size": list(carrier.batch_size),
            "traj_pool": self.collector._traj_pool.state_dict() if self.collector.track_traj_ids else None,
            "env": _base_env(self.collector.env).state_dict(),
            "assembler": None if self.assembler is None else self.assembler.state_dict(),
            "rng": global_rng_state(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Keeps the state until :meth:`attach` gives it a collector."""
        self._loaded = state_dict or None

    def attach(self, collector: Any) -> bool:
        """Follows ``collector`` from now on and applies a loaded state to it; returns whether it did."""
        self.collector = collector
        state, self._loaded = self._loaded, None
        if state is None:
            self.state_dict()  # an env that cannot save its episodes says so now, not at the first checkpoint
            return False
        _base_env(collector.env).load_state_dict(state["env"])
        if state["traj_pool"] is not None:  # the trajectory ids go on where they were
            collector._traj_pool.load_state_dict(state["traj_pool"])
        saved = TensorDict(state["carrier"], batch_size=state["carrier_batch_size"])
        collector._carrier.update(saved.to(collector._carrier.device))
        if self.assembler is not None and state["assembler"] is not None:
            self.assembler.load_state_dict(state["assembler"])
        set_global_rng_state(state["rng"])  # building the collector drew from the global streams
        return True


class EnvState:
    """A checkpoint target for an env outside the collector (the evaluation env): its episodes and generators.

    Evaluations after a resume then see the same episodes as an uninterrupted run's. An env that cannot
    save its episodes (see :func:`saves_episodes`) saves its state dict without them.
    """

    optional_in_checkpoint = True  # checkpoints before it: the env starts afresh

    def __init__(self, env: Any) -> None:
        self.env = env

    def state_dict(self) -> dict[str, Any]:
        """The base env's ``state_dict()``."""
        return _base_env(self.env).state_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict` into the base env."""
        _base_env(self.env).load_state_dict(state_dict)


def saves_episodes(env: Any) -> bool:
    """Whether ``env``'s ``state_dict()`` holds its episodes in flight (it defines ``get_extra_state``)."""
    return type(env).get_extra_state is not torch.nn.Module.get_extra_state


def _base_env(env: Any) -> Any:
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


@dataclass(frozen=True)
class RunStart:
    """Where a run goes and what it restored.

    Attributes:
        run_dir: the run directory (a resumed run's own).
        resumed: whether a checkpoint was restored.
        logger_state: the logger's saved state (``None`` on a first start).
        spent: a resumed run's summary when it has nothing left to train, else ``None``.
    """

    run_dir: Path
    resumed: bool
    logger_state: Any = None
    spent: dict[str, Any] | None = None


def start_or_resume(
    cfg: Any, run_dir: Path, checkpoint_path: Path | None, counters: dict[str, Any], /, **targets: Any
) -> RunStart:
    """Starts a run in ``run_dir`` (saving its config), or restores ``targets`` and ``counters``.

    Args:
        cfg: the trainer config.
        run_dir: the directory of a first start.
        checkpoint_path: the checkpoint to resume from (see
            :func:`~torchrl_statebelief.experiment.resume.checked_resume_path`), or ``None``.
        counters: the run's counters, updated in place from the checkpoint.
        **targets: what the checkpoint restores in place (modules, optimizers, buffers, …).
    """
    if checkpoint_path is None:
        save_run_config(cfg, run_dir)
        return RunStart(Path(run_dir), resumed=False)
    logger_state, spent = restore_run(cfg, checkpoint_path, counters, **targets)
    run_dir = Path(checkpoint_path).parent
    if spent is not None:
        print(f"RUN_DIR={run_dir}")
    return RunStart(run_dir, resumed=True, logger_state=logger_state, spent=spent)


class RunLoop:
    """Collect → store → update → evaluate → log → checkpoint until the frame budget or the time limit.

    Args:
        collector: yields batches (a TorchRL ``Collector``, or any iterable of tensordicts); shut down at
            the end when it has ``shutdown``.
        schedule: the cadence of logs, evaluations, checkpoints and the stop.
        counters: the run's counters (see :func:`initial_counters`), updated in place.
        logger: a TorchRL logger (``log_metrics(row, step=...)``).
        run_dir: where ``checkpoint.pt`` goes.
        process_batch: ``process_batch(batch, scalars)`` stores a batch and makes the updates it buys,
            adding what it measures to ``scalars`` (a :class:`ScalarMeans`).
        evaluate: runs the greedy evaluation and returns named scalars (logged as ``eval/<name>``).
        checkpoint_state: what a checkpoint holds beside the counters and the logger.
        log_extras: returns the recipe's counters to add to every log row.
        progress_postfix: the progress bar's postfix after an evaluation, from its results.
        desc: the progress bar's label.
    """

    def __init__(
        self,
        collector: Iterable[Any],
        *,
        schedule: RunSchedule,
        counters: dict[str, Any],
        logger: Any,
        run_dir: str | os.PathLike[str],
        process_batch: Callable[[Any, ScalarMeans], None],
        evaluate: Callable[[], dict[str, float]],
        checkpoint_state: Mapping[str, Any],
        log_extras: Callable[[], dict[str, float]] | None = None,
        progress_postfix: Callable[[dict[str, float]], dict[str, str]] | None = None,
        desc: str = "",
    ) -> None:
        self.collector = collector
        self.schedule = schedule
        self.counters = counters
        self.logger = logger
        self.run_dir = Path(run_dir)
        self.process_batch = process_batch
        self._evaluate = evaluate
        self.checkpoint_state = dict(checkpoint_state)
        self.log_extras = log_extras
        self.progress_postfix = progress_postfix
        self.desc = desc
        self.scalars = ScalarMeans()
        self.last_eval: dict[str, float] = {}
        self.preempted_by: str | None = None
        self._segment_start = time.perf_counter()

    def elapsed(self) -> float:
        """Training seconds over every start of the run."""
        return self.counters["elapsed"] + time.perf_counter() - self._segment_start

    def evaluate(self) -> dict[str, float]:
        """Evaluates, logs ``eval/*`` at the current frame and schedules the next evaluation."""
        self.last_eval = self._evaluate()
        frames = self.counters["frames"]
        self.logger.log_metrics(
            {f"eval/{name}": value for name, value in self.last_eval.items()}, step=frames
        )
        self.counters["next_eval"] = frames + self.schedule.eval_every
        return self.last_eval

    def checkpoint(self) -> None:
        """Writes ``checkpoint.pt`` atomically: the state, the counters and the logger."""
        save_checkpoint(
            self.run_dir / CHECKPOINT_FILENAME,
            **self.checkpoint_state,
            counters={**self.counters, "elapsed": self.elapsed()},
            logger=self.logger,
        )

    def run(self) -> bool:
        """Trains to the frame budget (or the time limit), then evaluates and checkpoints once more.

        On SIGTERM or SIGUSR1 (:data:`PREEMPTION_SIGNALS`) the loop finishes the batch at hand, writes
        the checkpoint without the final evaluation, and stops with :attr:`preempted_by` set to the
        signal's name: a requeued job resumes from that checkpoint.

        Returns:
            Whether the time limit (or a pre-emption signal) stopped the run before its frame budget.
        """
        counters, total = self.counters, self.schedule.total_frames
        stopped_early = False
        initial = min(counters["frames"], total)
        lines = None
        if is_quiet():  # no bar: a line every progress_interval_s instead
            lines = ProgressLines(
                total, desc=self.desc, interval_s=self.schedule.progress_interval_s, initial=initial
            )
        with (
            _preemption_handlers() as stop,
            progress_bar(total, initial=initial, desc=self.desc, unit="frames") as bar,
        ):
            if counters["next_eval"] <= counters["frames"] < total:
                self.evaluate()
            body_end = time.perf_counter()
            for batch in self.collector:
                if counters["frames"] >= total:
                    break
                self.scalars.add("time/collect_ms", 1e3 * (time.perf_counter() - body_end))
                frames = batch.numel()
                counters["frames"] += frames
                bar.update(min(frames, total - bar.n))
                self.process_batch(batch, self.scalars)
                self._after_batch(bar)
                if lines is not None:
                    lines.update(counters["frames"], **self._progress_fields())
                if stop.signal is not None:
                    self.preempted_by = stop.signal
                    stopped_early = True
                    break
                if self._out_of_time():
                    stopped_early = True
                    break
                body_end = time.perf_counter()
        if self.preempted_by is None:
            self.evaluate()
        self.checkpoint()  # before the shutdown: the checkpoint may hold the collection in flight
        self._shutdown_collector()
        return stopped_early

    def _after_batch(self, bar: Any) -> None:
        counters, schedule = self.counters, self.schedule
        if counters["frames"] >= counters["next_log"]:
            self._log_row()
        if counters["frames"] >= counters["next_eval"]:
            self.evaluate()
            bar.set_postfix(**self._progress_fields())
        if counters["frames"] >= counters["next_checkpoint"]:
            self.checkpoint()
            counters["next_checkpoint"] = counters["frames"] + schedule.checkpoint_every
            if schedule.crash_at_frames is not None and counters["frames"] >= schedule.crash_at_frames:
                self._shutdown_collector()
                os._exit(CRASH_EXIT_CODE)

    def _progress_fields(self) -> dict[str, str]:
        if self.progress_postfix is None or not self.last_eval:
            return {}
        return self.progress_postfix(self.last_eval)

    def _log_row(self) -> None:
        frames, elapsed = self.counters["frames"], self.elapsed()
        row = self.scalars.pop()
        if self.log_extras is not None:
            row.update(self.log_extras())
        row.update({"time/elapsed_s": elapsed, "time/frames_per_s": frames / max(elapsed, 1e-9)})
        self.logger.log_metrics(row, step=frames)
        self.counters["next_log"] = frames + self.schedule.log_every

    def _out_of_time(self) -> bool:
        limit = self.schedule.time_limit_minutes
        return limit is not None and self.elapsed() > 60.0 * limit

    def _shutdown_collector(self) -> None:
        shutdown = getattr(self.collector, "shutdown", None)
        if shutdown is not None:
            shutdown()


def plot_run_curves(run_dir: Path, curves: Iterable[str], *, title: str) -> Path | None:
    """``learning_curves.png`` of the ``curves`` a run logged; skipped (with a note) when it logged none."""
    logged = read_scalars(Path(run_dir) / "logs")
    present = [name for name in curves if name in logged]
    if not present:  # a run too short for a single update or episode
        print("learning curves skipped: nothing to plot yet", file=sys.stderr)
        return None
    return plot_learning_curves(
        Path(run_dir) / "logs", present, Path(run_dir) / "learning_curves.png", title=title
    )


def finish_preempted_run(loop: RunLoop, logger: Any) -> dict[str, Any]:
    """Closes the logger of a pre-empted run and says how to resume it; writes no final model or summary.

    Returns:
        ``{"preempted_by": <signal>, "frames": ..., "run_dir": ...}``.
    """
    logger.shutdown()
    frames, run_dir = loop.counters["frames"], loop.run_dir
    print(
        f"{loop.preempted_by} at {frames} frames: checkpoint written to {run_dir / CHECKPOINT_FILENAME}; "
        f"resume with the run's overrides and resume={run_dir}",
        file=sys.stderr,
    )
    print(f"RUN_DIR={run_dir}")
    return {"preempted_by": loop.preempted_by, "frames": frames, "run_dir": str(run_dir)}


def finish_run(run_dir: Path, logger: Any, summary: dict[str, Any]) -> dict[str, Any]:
    """Closes the logger, writes ``summary.json`` and prints the summary and run directory lines."""
    logger.shutdown()
    write_run_summary(run_dir, summary)
    print("SUMMARY " + " ".join(f"{name}={value}" for name, value in summary.items()))
    print(f"RUN_DIR={run_dir}")
    return summary
