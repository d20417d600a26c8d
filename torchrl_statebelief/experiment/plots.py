"""Learning-curve figures drawn from a run's CSV logs."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from torchrl_statebelief.experiment.loggers import read_scalars

__all__ = ["plot_learning_curves"]


def plot_learning_curves(
    csv_dir: str | os.PathLike[str],
    metrics: Sequence[str],
    path: str | os.PathLike[str],
    *,
    title: str | None = None,
    x_label: str = "environment steps",
) -> Path:
    """Draws one panel per metric from ``read_scalars(csv_dir)`` and saves a PNG.

    Args:
        csv_dir: the CSV logger's directory (``<run_dir>/logs``).
        metrics: metric names, e.g. ``["eval/win_rate", "train/loss"]``.
        path: the PNG to write.

    Keyword Args:
        title: figure title.
        x_label: label of the shared x axis (the logged step).

    Raises:
        KeyError: a metric was never logged; the message lists the logged ones.

    Examples:
        >>> import tempfile
        >>> from torchrl.record.loggers import CSVLogger
        >>> root = tempfile.mkdtemp()
        >>> logger = CSVLogger("logs", log_dir=root)
        >>> for step in range(3): logger.log_scalar("eval/return", step * 2.0, step=step)
        >>> plot_learning_curves(f"{root}/logs", ["eval/return"], f"{root}/curve.png").name
        'curve.png'
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = read_scalars(csv_dir)
    missing = [metric for metric in metrics if metric not in curves]
    if missing:
        raise KeyError(f"Metrics {missing} were never logged in {str(csv_dir)!r}; logged: {sorted(curves)}.")
    figure, axes = plt.subplots(1, len(metrics), figsize=(4.5 * len(metrics), 3.5), squeeze=False)
    for axis, metric in zip(axes[0], metrics, strict=True):
        steps, values = zip(*curves[metric], strict=True)
        axis.plot(steps, values, marker="." if len(steps) < 50 else None)
        axis.set_title(metric)
        axis.set_xlabel(x_label)
        axis.grid(alpha=0.3)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
