"""Hydra helpers shared by every trainer.

Each trainer is a plain Hydra app whose config lists ``common`` in its defaults::

    # configs/my_trainer.yaml
    defaults:
      - common
      - logger: csv
      - _self_

    # trainers/my_trainer.py
    @hydra.main(config_path="../configs", config_name="my_trainer", version_base="1.3")
    def main(cfg: DictConfig) -> None:
        run_dir = run_directory()
        seed_everything(cfg.seed)
        logger = make_logger(cfg, log_dir=run_dir)

``configs/common.yaml`` puts every run under ``runs/<trainer>/<timestamp>/`` (relative to
where the trainer is launched) and keeps the working directory unchanged, so relative
paths given on the command line mean what the user expects.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

__all__ = [
    "CHECKPOINT_FILENAME",
    "REPLAY_DIR",
    "config_to_dict",
    "resolve_resume_path",
    "run_directory",
    "save_config",
]

CHECKPOINT_FILENAME = "checkpoint.pt"
"""Name of the checkpoint file trainers keep in their run directory."""
REPLAY_DIR = "replay"
"""The directory beside the checkpoint where a replay buffer saved incrementally keeps its chunk files."""


def run_directory(trainer: str | None = None, *, root: str | os.PathLike[str] = "runs") -> Path:
    """The directory of the current run, created if needed.

    Under Hydra this is Hydra's output directory (``runs/<trainer>/<timestamp>/`` with
    ``configs/common.yaml``). Outside Hydra (a notebook, a test) it is
    ``<root>/<trainer>/<timestamp>/``.

    Args:
        trainer: name used outside Hydra; required there.

    Keyword Args:
        root: parent directory used outside Hydra. Defaults to ``"runs"``.

    Examples:
        >>> import tempfile
        >>> run_directory("demo", root=tempfile.mkdtemp()).parent.name
        'demo'
    """
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        directory = Path(HydraConfig.get().runtime.output_dir)
    else:
        if trainer is None:
            raise ValueError("run_directory() needs a trainer name when Hydra is not running.")
        stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S-%f")
        directory = Path(root) / trainer / stamp
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def config_to_dict(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """The config as a plain, fully resolved ``dict`` (what W&B and CSV logs record).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> config_to_dict(OmegaConf.create({"lr": 1e-3, "opt": {"lr": "${lr}"}}))
        {'lr': 0.001, 'opt': {'lr': 0.001}}
    """
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    return {key: config_to_dict(value) if isinstance(value, Mapping) else value for key, value in cfg.items()}


def save_config(cfg: DictConfig | Mapping[str, Any], directory: str | os.PathLike[str]) -> Path:
    """Writes the resolved config to ``<directory>/config.yaml`` and returns its path."""
    path = Path(directory) / "config.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(OmegaConf.to_yaml(OmegaConf.create(config_to_dict(cfg))))
    return path


def resolve_resume_path(resume: str | os.PathLike[str]) -> Path:
    """The checkpoint file that ``resume=...`` names: a checkpoint file or a run directory.

    Raises:
        FileNotFoundError: neither the file nor ``<directory>/checkpoint.pt`` exists.
    """
    path = Path(resume)
    if path.is_dir():
        path = path / CHECKPOINT_FILENAME
    if not path.is_file():
        raise FileNotFoundError(
            f"resume={str(resume)!r}: no checkpoint at {str(path)!r}. Pass a checkpoint file "
            f"or a run directory that holds {CHECKPOINT_FILENAME}."
        )
    return path
