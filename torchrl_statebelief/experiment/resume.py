"""A resume continues the run it names with that run's settings, or refuses.

``resume=<run>`` composes the config from the command line like any start, so a run started with
``wae.lr=1e-4`` and resumed without that override would silently continue with the default. A trainer
therefore writes the config of a run's first start to ``<run_dir>/run_config.yaml`` once
(:func:`save_run_config`; resumes never rewrite it) and, before it restores a checkpoint, compares the
resuming config with it (:func:`check_resume_config`). Only the keys of :data:`RESUME_MAY_CHANGE` (the
resume itself, the frame budget, the time limit, threads, device, logging and checkpoint cadence, the crash
hook of the tests) may differ. A run from before this file existed is compared with its ``logs/config.yaml``
(the config of its latest start).

Examples:
    >>> import tempfile
    >>> from omegaconf import OmegaConf
    >>> run_dir = tempfile.mkdtemp()
    >>> _ = save_run_config(OmegaConf.create({"lr": 1e-3, "time_limit_minutes": 30}), run_dir)
    >>> check_resume_config(OmegaConf.create({"lr": 1e-3, "time_limit_minutes": 300}), run_dir).name
    'run_config.yaml'
    >>> other = OmegaConf.create({"lr": 1e-4, "time_limit_minutes": 300})
    >>> check_resume_config(other, run_dir)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: resume=... would change the run's settings: lr=0.0001 (the run: lr=0.001). ...
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_statebelief.experiment.checkpoint import load_checkpoint
from torchrl_statebelief.experiment.config import CHECKPOINT_FILENAME, config_to_dict, resolve_resume_path
from torchrl_statebelief.experiment.loggers import CSV_SUBDIR
from torchrl_statebelief.experiment.run_summary import spent_run_summary, write_text_atomic

__all__ = [
    "RESUME_AUTO",
    "RESUME_MAY_CHANGE",
    "RUN_CONFIG_FILENAME",
    "check_resume_config",
    "checked_resume_path",
    "restore_run",
    "save_run_config",
]

RUN_CONFIG_FILENAME = "run_config.yaml"
"""The config of a run's first start, in its run directory."""

RESUME_AUTO = "auto"
"""``resume=auto``: continue the run directory's own checkpoint if there is one, else start (sweeps)."""

RESUME_MAY_CHANGE = (
    "resume",
    "collector.total_frames",
    "time_limit_minutes",
    "crash_at_frames",
    "num_threads",
    "reuse_freed_memory",
    "device",
    "logger",
    "log_every",
    "checkpoint_every",
    "progress",
)
"""Config keys (and sections) a resume may set to other values than the run's first start: what bounds, paces,
logs or saves the training without changing what it computes."""


def save_run_config(cfg: DictConfig | Mapping[str, Any], run_dir: str | os.PathLike[str]) -> Path:
    """Writes the resolved config of a run's first start to ``<run_dir>/run_config.yaml`` (atomically)."""
    return write_text_atomic(Path(run_dir) / RUN_CONFIG_FILENAME, OmegaConf.to_yaml(config_to_dict(cfg)))


def check_resume_config(
    cfg: DictConfig | Mapping[str, Any],
    run_dir: str | os.PathLike[str],
    *,
    may_change: Iterable[str] = RESUME_MAY_CHANGE,
) -> Path | None:
    """Refuses a resume whose config differs from the run's own outside ``may_change``.

    Keys that only one of the two configs has are not compared: an option added to the trainer after the
    run started, or one removed since.

    Args:
        cfg: the resuming config.
        run_dir: the run directory the resume continues.

    Keyword Args:
        may_change: keys, or section prefixes, allowed to differ. Defaults to :data:`RESUME_MAY_CHANGE`.

    Returns:
        The file compared against: ``run_config.yaml``, else the older runs' ``logs/config.yaml``; ``None``
        (with a warning) when the run directory has neither, e.g. a checkpoint copied out of its run.

    Raises:
        ValueError: some key differs; the message lists each with both values.
    """
    run_dir = Path(run_dir)
    reference = next(
        (
            path
            for path in (run_dir / RUN_CONFIG_FILENAME, run_dir / CSV_SUBDIR / "config.yaml")
            if path.is_file()
        ),
        None,
    )
    if reference is None:
        warnings.warn(
            f"resume=...: {str(run_dir)!r} holds neither {RUN_CONFIG_FILENAME} nor "
            f"{CSV_SUBDIR}/config.yaml, so the resumed settings cannot be compared with the run's own.",
            stacklevel=2,
        )
        return None
    saved = _leaves(config_to_dict(OmegaConf.load(reference)))
    given = _leaves(config_to_dict(cfg))
    allowed = tuple(may_change)
    changed = sorted(
        key
        for key in saved.keys() & given.keys()
        if saved[key] != given[key] and not any(key == a or key.startswith(a + ".") for a in allowed)
    )
    if changed:
        listed = ", ".join(f"{key}={given[key]!r} (the run: {key}={saved[key]!r})" for key in changed)
        raise ValueError(
            f"resume=... would change the run's settings: {listed}. Resume with the run's own values (pass "
            f"the overrides it was started with; its config is {str(reference)!r}), or start a new run to "
            f"train with other settings. Only {', '.join(allowed)} may change on a resume."
        )
    return reference


def checked_resume_path(
    cfg: DictConfig | Mapping[str, Any], run_dir: str | os.PathLike[str] | None = None
) -> Path | None:
    """The checkpoint ``cfg.resume`` names, its run's config checked (:func:`check_resume_config`); ``None``
    for a first start. Trainers call it before they build anything.

    ``resume=auto`` (what sweeps set, :data:`RESUME_AUTO`) continues the run in ``run_dir`` when it holds a
    checkpoint and starts it there otherwise, so a re-launched sweep whose run directories follow from its
    overrides resumes its interrupted runs and returns at once from its finished ones.
    """
    resume = cfg.get("resume")
    if not resume:
        return None
    if resume == RESUME_AUTO:
        if run_dir is None:
            raise ValueError("resume=auto continues the run directory's own checkpoint: pass run_dir.")
        checkpoint_path = Path(run_dir) / CHECKPOINT_FILENAME
        if not checkpoint_path.is_file():
            return None
    else:
        checkpoint_path = resolve_resume_path(resume)
    check_resume_config(cfg, checkpoint_path.parent)
    return checkpoint_path


def restore_run(
    cfg: DictConfig | Mapping[str, Any],
    checkpoint_path: str | os.PathLike[str],
    counters: dict[str, Any],
    /,
    **targets: Any,
) -> tuple[Any, dict[str, Any] | None]:
    """Restores a resumed run from its checkpoint: ``targets`` in place, ``counters`` from the saved ones.

    The trainers' checkpoints hold ``counters`` (with ``frames``, ``elapsed`` in seconds and ``starts``) and
    ``logger`` (the logger's state) beside the ``targets``. A run with training left (see
    :func:`~torchrl_statebelief.experiment.run_summary.spent_run_summary`, against
    ``cfg.collector.total_frames`` and ``cfg.time_limit_minutes``) counts one more start in
    ``counters["starts"]``.

    Returns:
        The logger's saved state, and the run's summary when it has nothing left to train (else ``None``).
    """
    saved = load_checkpoint(checkpoint_path, **targets)
    counters.update(saved["counters"])
    spent = spent_run_summary(
        Path(checkpoint_path).parent,
        frames=counters["frames"],
        total_frames=int(cfg["collector"]["total_frames"]),
        elapsed_s=counters["elapsed"],
        time_limit_minutes=cfg.get("time_limit_minutes"),
    )
    if spent is None:
        counters["starts"] += 1
    return saved["logger"], spent


def _leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, Mapping):
        return {prefix: tree}
    leaves: dict[str, Any] = {}
    for key, value in tree.items():
        leaves.update(_leaves(value, f"{prefix}.{key}" if prefix else str(key)))
    return leaves
