"""Logger factory: TorchRL's CSV and W&B loggers behind one config, same metric names in each.

The ``logger`` section of a trainer config (``configs/logger/*.yaml``) chooses the
backends. CSV is always available and is what the learning-curve plots read; W&B runs
``offline`` by default (no network, no login), ``online`` only when asked and when
credentials exist, or ``disabled``.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.record.loggers import CSVLogger, Logger

from torchrl_statebelief.experiment.config import config_to_dict, run_directory, save_config

__all__ = ["CSV_SUBDIR", "MultiLogger", "WANDB_MODES", "make_logger", "read_scalars"]

CSV_SUBDIR = "logs"
"""Sub-directory of the run directory holding ``scalars/<metric>.csv`` and ``config.yaml``."""
WANDB_MODES = ("offline", "online", "disabled")
_BACKENDS = ("csv", "wandb")


class MultiLogger(Logger):
    """Fans every call out to several TorchRL loggers, under the same names.

    Args:
        loggers: the backends, e.g. a ``CSVLogger`` and a ``WandbLogger``.

    Examples:
        >>> import tempfile
        >>> from torchrl.record.loggers import CSVLogger
        >>> root = tempfile.mkdtemp()
        >>> logger = MultiLogger([CSVLogger("a", log_dir=root), CSVLogger("b", log_dir=root)])
        >>> logger.log_scalar("train/loss", 0.5, step=1)
        >>> read_scalars(f"{root}/b")["train/loss"]
        [(1, 0.5)]
    """

    def __init__(self, loggers: Sequence[Logger]) -> None:
        if not loggers:
            raise ValueError("MultiLogger needs at least one logger.")
        self.loggers = tuple(loggers)
        super().__init__(exp_name=self.loggers[0].exp_name, log_dir=self.loggers[0].log_dir)

    def _create_experiment(self) -> tuple[Any, ...]:
        return tuple(logger.experiment for logger in self.loggers)

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        for logger in self.loggers:
            logger.log_scalar(name, value, step=step)

    def log_metrics(
        self, metrics: Mapping[str, Any] | TensorDictBase, step: int | None = None, *, keys_sep: str = "/"
    ) -> dict[str, Any]:
        """Logs a batch of scalars to every backend (one W&B history row per call)."""
        logged: dict[str, Any] = {}
        for logger in self.loggers:
            logged = logger.log_metrics(metrics, step=step, keys_sep=keys_sep)
        return logged

    def log_video(self, name: str, video: Tensor, step: int | None = None, **kwargs: Any) -> None:
        for logger in self.loggers:
            logger.log_video(name, video, step=step, **kwargs)

    def log_hparams(self, cfg: DictConfig | Mapping[str, Any]) -> None:
        for logger in self.loggers:
            logger.log_hparams(cfg)

    def log_histogram(self, name: str, data: Sequence, **kwargs: Any) -> None:
        """Logs a histogram to the backends that support histograms (W&B, not CSV)."""
        supported = 0
        for logger in self.loggers:
            try:
                logger.log_histogram(name, data, **kwargs)
                supported += 1
            except NotImplementedError:
                continue
        if not supported:
            raise NotImplementedError(f"None of {self!r} logs histograms.")

    def flush(self, timeout: float | None = None) -> None:
        for logger in self.loggers:
            logger.flush(timeout)

    def shutdown(self, timeout: float | None = None) -> None:
        if self._service_shutdown:
            return
        for logger in self.loggers:
            logger.shutdown(timeout)
        self._service_shutdown = True

    def state_dict(self) -> dict[str, Any]:
        return {"backends": [logger.state_dict() for logger in self.loggers]}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        backends = state_dict["backends"]
        if len(backends) != len(self.loggers):
            raise ValueError(
                f"Logger state has {len(backends)} backends but this logger has {len(self.loggers)}: "
                "resume with the same logger config."
            )
        for logger, state in zip(self.loggers, backends, strict=True):
            logger.load_state_dict(state)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(repr(logger) for logger in self.loggers)})"


def make_logger(
    cfg: DictConfig | Mapping[str, Any],
    *,
    log_dir: str | os.PathLike[str] | None = None,
    state: Mapping[str, Any] | None = None,
) -> MultiLogger:
    """Builds the loggers named in ``cfg.logger`` and records the full config in each.

    ``cfg.logger`` holds ``backends`` (any of ``"csv"``, ``"wandb"``), ``project``,
    ``exp_name`` (``None``: the run directory's ``<trainer>/<timestamp>``) and ``wandb``
    options (``mode``: ``offline`` | ``online`` | ``disabled``; ``entity``, ``group``,
    ``tags``; a sweep's runs share the experiment's ``group`` and carry their Hydra overrides in the W&B
    config under ``overrides``). CSV files go to ``<log_dir>/logs/scalars/<metric>.csv`` with the resolved
    config in ``<log_dir>/logs/config.yaml``; offline W&B runs go to ``<log_dir>/wandb/``.

    Args:
        cfg: the trainer's full config; it must have a ``logger`` section.

    Keyword Args:
        log_dir: the run directory. Defaults to :func:`run_directory`.
        state: a logger ``state_dict()`` saved in a checkpoint: resumes the same W&B
            run and the CSV step counters.

    Raises:
        KeyError: ``cfg`` has no ``logger`` section.
        ValueError: an unknown backend or W&B mode.
        RuntimeError: ``mode=online`` without W&B credentials (it never prompts).

    Examples:
        >>> import tempfile
        >>> cfg = {"lr": 1e-3, "logger": {"backends": ["csv"]}}
        >>> logger = make_logger(cfg, log_dir=tempfile.mkdtemp())
        >>> logger.log_metrics({"train/loss": 0.25}, step=3)
        {'train/loss': 0.25}
        >>> read_scalars(Path(logger.log_dir) / "logs")["train/loss"]
        [(3, 0.25)]
    """
    if "logger" not in cfg:
        raise KeyError("The config has no 'logger' section: add `- logger: csv` to its defaults.")
    options = cfg["logger"]
    backends = list(dict.fromkeys(options.get("backends", ["csv"])))
    unknown = sorted(set(backends) - set(_BACKENDS))
    if unknown or not backends:
        raise ValueError(f"logger.backends={backends} must be a non-empty subset of {list(_BACKENDS)}.")
    log_dir = Path(log_dir) if log_dir is not None else run_directory(options.get("exp_name") or "experiment")
    log_dir.mkdir(parents=True, exist_ok=True)
    exp_name = options.get("exp_name") or f"{log_dir.parent.name}/{log_dir.name}"
    full_config = config_to_dict(cfg)

    loggers: list[Logger] = []
    for backend in backends:
        if backend == "csv":
            loggers.append(CSVLogger(exp_name=CSV_SUBDIR, log_dir=str(log_dir)))
            save_config(full_config, log_dir / CSV_SUBDIR)
        else:
            saved_id = _saved_wandb_id(state, backends.index("wandb")) if state else None
            config = {**full_config, "overrides": _launch_overrides()}  # a sweep's runs differ by them
            wandb_logger = _make_wandb_logger(
                options, exp_name=exp_name, log_dir=log_dir, config=config, run_id=saved_id
            )
            loggers.append(wandb_logger)
    logger = MultiLogger(loggers)
    if state is not None:
        logger.load_state_dict(state)
    return logger


def read_scalars(csv_dir: str | os.PathLike[str]) -> dict[str, list[tuple[int, float]]]:
    """Reads the scalars a ``CSVLogger`` wrote, by metric name, sorted by step.

    A step logged twice (a run resumed from a checkpoint re-logs the steps after it)
    keeps its last value.

    Args:
        csv_dir: the CSV logger's directory (``<run_dir>/logs``), which holds ``scalars/``.

    Raises:
        FileNotFoundError: ``<csv_dir>/scalars`` does not exist.
    """
    scalars_dir = Path(csv_dir) / "scalars"
    if not scalars_dir.is_dir():
        raise FileNotFoundError(f"No CSV scalars under {str(scalars_dir)!r}.")
    curves: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(scalars_dir.rglob("*.csv")):
        by_step: dict[int, float] = {}
        with open(path, newline="") as file:
            for step, value in csv.reader(file):
                by_step[int(step)] = float(value)
        curves[path.relative_to(scalars_dir).with_suffix("").as_posix()] = sorted(by_step.items())
    return curves


def _launch_overrides() -> list[str]:
    """The command line's (or the sweep job's) overrides of the running Hydra job; ``[]`` outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def _make_wandb_logger(
    options: Mapping[str, Any], *, exp_name: str, log_dir: Path, config: dict[str, Any], run_id: str | None
) -> Logger:
    from torchrl.record.loggers import WandbLogger

    wandb_options = options.get("wandb") or {}
    mode = wandb_options.get("mode", "offline")
    if mode not in WANDB_MODES:
        raise ValueError(f"logger.wandb.mode={mode!r} must be one of {list(WANDB_MODES)}.")
    if mode == "online":
        import wandb

        if not wandb.login(prompt=False, verify=False):
            raise RuntimeError(
                "logger.wandb.mode=online needs W&B credentials: set WANDB_API_KEY or run "
                "`wandb login` once. Or keep mode=offline (the default) and `wandb sync` the run later."
            )
    # WandbLogger(offline=True) sets WANDB_MODE for the whole process; undo that so a
    # later logger in the same process gets the mode its own config asks for.
    previous_mode = os.environ.get("WANDB_MODE")
    try:
        return WandbLogger(
            exp_name=exp_name,
            offline=mode == "offline",
            save_dir=str(log_dir),
            id=run_id,
            project=options.get("project"),
            entity=wandb_options.get("entity"),
            group=wandb_options.get("group"),
            tags=list(wandb_options.get("tags") or []),
            config=config,
            log_env_packages=bool(wandb_options.get("log_env_packages", False)),
            mode=mode,
        )
    finally:
        if previous_mode is None:
            os.environ.pop("WANDB_MODE", None)
        else:
            os.environ["WANDB_MODE"] = previous_mode


def _saved_wandb_id(state: Mapping[str, Any], index: int) -> str | None:
    backends = state.get("backends", [])
    if index >= len(backends):
        return None
    return backends[index].get("local", {}).get("id")
