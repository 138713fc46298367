"""Run logs: TorchRL's CSV logger always, and wandb in offline mode by default.

Both write under the run folder (``<run_dir>/csv/``, ``<run_dir>/wandb/``). CSV rows
are appended, so a resumed run continues the same files; the checkpoint records each
CSV file's length (:func:`csv_sizes`) and a resume cuts the files back to it
(:func:`truncate_csv`), so rows logged after the last checkpoint of a killed run are
not written twice.

Examples:
    >>> import tempfile
    >>> log = RunLogger(tempfile.mkdtemp(), "demo", wandb_mode="disabled")
    >>> log.log({"loss": 0.5}, step=1)
    >>> read_metric(log.run_dir, "loss")
    ([1], [0.5])
"""

from __future__ import annotations

import csv
import os
import pathlib
from typing import Any

from torchrl.record.loggers import CSVLogger


class RunLogger:
    """Fan scalar metrics out to a CSV logger and (optionally) an offline wandb run.

    Args:
        run_dir: the run folder.
        exp_name: experiment name (wandb run name, CSV sub-folder).
        wandb_mode: ``"offline"`` (default; no server needed) or ``"disabled"``.
        config: logged to wandb as the run config.
    """

    def __init__(self, run_dir: str | os.PathLike, exp_name: str, wandb_mode: str = "offline",
                 config: dict[str, Any] | None = None):
        if wandb_mode not in ("offline", "disabled"):
            raise ValueError(f"wandb mode must be 'offline' or 'disabled', got {wandb_mode!r}")
        self.run_dir = pathlib.Path(run_dir)
        self.loggers = [CSVLogger(exp_name=exp_name, log_dir=str(self.run_dir / "csv"))]
        if wandb_mode == "offline":
            os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            from torchrl.record.loggers.wandb import WandbLogger

            self.loggers.append(WandbLogger(exp_name=exp_name, offline=True, save_dir=str(self.run_dir),
                                            project="rlpack", config=config or {}))

    def log(self, metrics: dict[str, float], step: int) -> None:
        """Log every scalar of ``metrics`` at ``step``."""
        for logger in self.loggers:
            for name, value in metrics.items():
                logger.log_scalar(name, float(value), step=step)

    @property
    def csv_dir(self) -> pathlib.Path:
        """Folder holding one ``<metric>.csv`` (``step,value`` rows) per metric."""
        return pathlib.Path(self.loggers[0].experiment.log_dir) / "scalars"


def csv_sizes(run_dir: str | os.PathLike) -> dict[str, int]:
    """Byte length of every CSV log file of a run, by path relative to ``run_dir``.

    Examples:
        >>> csv_sizes("/nonexistent")
        {}
    """
    root = pathlib.Path(run_dir)
    return {p.relative_to(root).as_posix(): p.stat().st_size for p in sorted(root.glob("csv/**/*.csv"))}


def truncate_csv(run_dir: str | os.PathLike, sizes: dict[str, int]) -> int:
    """Cut every CSV log file back to its length in ``sizes`` (files not in it to nothing).

    Returns:
        How many files were cut.
    """
    root, cut = pathlib.Path(run_dir), 0
    for rel, now in csv_sizes(root).items():
        keep = int(sizes.get(rel, 0))
        if now > keep:
            with open(root / rel, "r+b") as f:
                f.truncate(keep)
            cut += 1
    return cut


# ------------------------------------------------------------------ reading a run's logs
def metric_files(run_dir: str | os.PathLike, metric: str) -> list[pathlib.Path]:
    """The CSV files of ``metric`` in a run (one per algorithm folder; usually one).

    Examples:
        >>> metric_files("/nonexistent", "loss")
        []
    """
    return sorted(pathlib.Path(run_dir).glob(f"csv/*/scalars/{metric}.csv"))


def read_metric(run_dir: str | os.PathLike, metric: str) -> tuple[list[int], list[float]]:
    """``(steps, values)`` of one metric of a run, sorted by step, the last value per step.

    Raises:
        FileNotFoundError: the run has no CSV log of ``metric`` (the message lists the
            metrics it has).
        ValueError: a row is not ``step,value`` (names the file and line).
    """
    files = metric_files(run_dir, metric)
    if not files:
        have = sorted(p.as_posix().split("/scalars/", 1)[1][:-len(".csv")]
                      for p in pathlib.Path(run_dir).glob("csv/*/scalars/**/*.csv"))
        raise FileNotFoundError(f"{run_dir}: no CSV log of {metric!r} (logged metrics: {have})")
    points: dict[int, float] = {}
    for path in files:
        with open(path, newline="", encoding="utf-8") as f:
            for n, row in enumerate(csv.reader(f), 1):
                if not row:
                    continue
                try:
                    points[int(float(row[0]))] = float(row[1])
                except (IndexError, ValueError):
                    raise ValueError(f"{path}:{n}: expected 'step,value', got {row!r}") from None
    steps = sorted(points)
    return steps, [points[s] for s in steps]
