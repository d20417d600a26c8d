"""The experiment toolkit every trainer uses: config, logging, checkpoints, seeding, progress, plots.

Examples:
    >>> import tempfile, torch
    >>> from torchrl_statebelief.experiment import make_logger, save_checkpoint, load_checkpoint
    >>> run_dir = tempfile.mkdtemp()
    >>> logger = make_logger({"logger": {"backends": ["csv"]}}, log_dir=run_dir)
    >>> logger.log_scalar("train/loss", 1.0, step=0)
    >>> net = torch.nn.Linear(3, 1)
    >>> _ = save_checkpoint(f"{run_dir}/checkpoint.pt", net=net, frames=0, logger=logger)
    >>> load_checkpoint(f"{run_dir}/checkpoint.pt", net=net)["frames"]
    0
"""

from torchrl_statebelief.experiment.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from torchrl_statebelief.experiment.config import (
    CHECKPOINT_FILENAME,
    REPLAY_DIR,
    config_to_dict,
    resolve_resume_path,
    run_directory,
    save_config,
)
from torchrl_statebelief.experiment.loggers import CSV_SUBDIR, MultiLogger, make_logger, read_scalars
from torchrl_statebelief.experiment.plots import plot_learning_curves
from torchrl_statebelief.experiment.progress import ProgressLines, is_quiet, progress_bar
from torchrl_statebelief.experiment.resume import (
    RESUME_AUTO,
    RESUME_MAY_CHANGE,
    RUN_CONFIG_FILENAME,
    check_resume_config,
    checked_resume_path,
    restore_run,
    save_run_config,
)
from torchrl_statebelief.experiment.run_summary import SUMMARY_FILENAME, spent_run_summary, write_run_summary
from torchrl_statebelief.experiment.seeding import seed_everything

__all__ = [
    "CHECKPOINT_FILENAME",
    "REPLAY_DIR",
    "CSV_SUBDIR",
    "CheckpointError",
    "RESUME_MAY_CHANGE",
    "RUN_CONFIG_FILENAME",
    "RESUME_AUTO",
    "SUMMARY_FILENAME",
    "MultiLogger",
    "ProgressLines",
    "check_resume_config",
    "checked_resume_path",
    "config_to_dict",
    "is_quiet",
    "load_checkpoint",
    "make_logger",
    "plot_learning_curves",
    "progress_bar",
    "read_scalars",
    "resolve_resume_path",
    "restore_run",
    "run_directory",
    "save_checkpoint",
    "save_config",
    "save_run_config",
    "seed_everything",
    "spent_run_summary",
    "write_run_summary",
]
