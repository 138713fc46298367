"""Plot training curves of one or more runs from their CSV logs to a PNG.

Every recipe of ``recipes/train.py`` logs one ``<metric>.csv`` (rows ``step,value``,
the step being the frames collected so far) per metric under
``RUN_DIR/csv/<algorithm>/scalars/``. This script draws one panel per metric and
one line per run, x = frames::

    python recipes/plot.py runs/acktr_cut1 runs/ppo_cut1 --out docs/figures/baselines_cut1.png
    python recipes/plot.py runs/acktr_cut1 --metrics train/utilization eval/utilization loss \\
        --smooth 20 --labels ACKTR --out outputs/acktr_cut1.png

A resumed run may log a step twice (the rows after its last checkpoint); the last
value of each step is kept. ``--hline NAME=VALUE`` draws a reference level (e.g. a
published utilisation) on the utilisation panels.

The seed paper's Fig. 4 (training curves with and without the symmetry augmentation,
one panel per data set) from pairs of AlphaBPP runs (``--augment`` / ``--no-augment``)::

    python recipes/plot.py --augmentation cut1=runs/alphabpp_cut1,runs/alphabpp_cut1_noaug \
        rs=runs/alphabpp_rs,runs/alphabpp_rs_noaug --smooth 20 --out docs/figures/augmentation.png
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

from rlpack.atomic import atomic_open
from rlpack.training.logging import metric_files, read_metric  # noqa: F401 (re-exported)

DEFAULT_METRICS = ("train/utilization", "eval/utilization")


def smooth(values: list[float], window: int) -> list[float]:
    """Trailing moving average over ``window`` points (1 = unchanged).

    Examples:
        >>> smooth([1.0, 3.0, 5.0, 7.0], 2)
        [1.0, 2.0, 4.0, 6.0]
    """
    if window <= 1:
        return list(values)
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v
        if i >= window:
            total -= values[i - window]
        out.append(total / min(i + 1, window))
    return out


def plot_runs(runs: list[str], out: str | os.PathLike, metrics: list[str] = list(DEFAULT_METRICS),
              labels: list[str] | None = None, window: int = 1,
              hlines: dict[str, float] | None = None, title: str | None = None) -> pathlib.Path:
    """One panel per metric, one line per run; writes the PNG atomically.

    Args:
        runs: run folders.
        out: PNG path (folders are created).
        metrics: metric names as logged (``train/utilization``, ``eval/utilization``, ``loss``...).
        labels: legend names (default: the run folders' names).
        window: moving-average window (points).
        hlines: name -> value reference levels drawn on ``*utilization`` panels.
        title: figure title.

    Returns:
        The PNG path.

    Raises:
        FileNotFoundError: a run lacks every requested metric.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    labels = labels or [pathlib.Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(labels)} labels for {len(runs)} runs")
    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 3.6), squeeze=False)
    for run, label in zip(runs, labels):
        found = 0
        for ax, metric in zip(axes[0], metrics):
            try:
                steps, values = read_metric(run, metric)
            except FileNotFoundError:
                continue
            found += 1
            ax.plot(steps, smooth(values, window), label=label,
                    marker="." if len(steps) < 30 else None)
        if not found:
            plt.close(fig)
            raise FileNotFoundError(f"{run}: none of the metrics {metrics} is logged")
    for ax, metric in zip(axes[0], metrics):
        if metric.endswith("utilization"):
            for name, value in (hlines or {}).items():
                ax.axhline(value, ls="--", lw=1, color="gray")
                ax.annotate(name, (0, value), xycoords=("axes fraction", "data"),
                            textcoords="offset points", xytext=(4, 3), fontsize=8, color="gray")
        ax.set_title(metric + (f" (moving mean of {window})" if window > 1 else ""), fontsize=10)
        ax.set_xlabel("frames (env steps)")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out)


def plot_augmentation(pairs: dict[str, tuple[str, str]], out: str | os.PathLike,
                      metric: str = "train/utilization", window: int = 1) -> pathlib.Path:
    """The seed paper's Fig. 4: per data set, the run with augmentation vs the one without.

    Args:
        pairs: data set name -> ``(run with augmentation, run without)`` folders.
        out: PNG path (folders are created; written atomically).
        metric: the curve (default: episode utilisation of the training episodes).
        window: moving-average window (points).

    Returns:
        The PNG path.

    Raises:
        FileNotFoundError: a run lacks ``metric``.

    Examples:
        >>> plot_augmentation({"cut1": ("/nonexistent/a", "/nonexistent/b")}, "/tmp/x.png")
        Traceback (most recent call last):
        ...
        FileNotFoundError: /nonexistent/a: no CSV log of 'train/utilization' (logged metrics: [])
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    curves = {name: [read_metric(run, metric) for run in runs] for name, runs in pairs.items()}
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.5 * len(pairs), 3.4), squeeze=False)
    for ax, (name, (with_aug, without)) in zip(axes[0], curves.items()):
        for (steps, values), label, color in ((with_aug, "with augmentation", "tab:orange"),
                                              (without, "without", "tab:cyan")):
            ax.plot(steps, smooth(values, window), label=label, color=color)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("frames (env steps)")
        ax.set_ylabel(metric + (f" (moving mean of {window})" if window > 1 else ""), fontsize=8)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


def _save(fig, out: str | os.PathLike) -> pathlib.Path:
    """Write ``fig`` as a PNG atomically and close it."""
    import matplotlib.pyplot as plt

    out = pathlib.Path(out)
    try:
        with atomic_open(out, "wb") as f:
            fig.savefig(f, format="png", dpi=120)
    finally:
        plt.close(fig)
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", help="run folders (RUN_DIR of recipes/train.py)")
    p.add_argument("--augmentation", nargs="+", default=None, metavar="NAME=WITH,WITHOUT",
                   help="the paper's Fig. 4 instead: per data set, runs with and without augmentation")
    p.add_argument("--metrics", nargs="+", default=list(DEFAULT_METRICS),
                   help="logged metric names (default: %(default)s)")
    p.add_argument("--labels", nargs="+", default=None, help="legend names, one per run")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window in points")
    p.add_argument("--hline", action="append", default=[], metavar="NAME=VALUE",
                   help="reference utilisation level, e.g. 'Zhao et al. 2021=0.734'")
    p.add_argument("--title", default=None)
    p.add_argument("--out", default="outputs/curves.png", help="PNG path (default: %(default)s)")
    args = p.parse_args(argv)
    try:
        args.hlines = {k: float(v) for k, v in (h.rsplit("=", 1) for h in args.hline)}
    except ValueError:
        p.error(f"--hline takes NAME=VALUE, got {args.hline}")
    if args.augmentation is not None:
        try:
            args.pairs = {k: tuple(v.split(",")) for k, v in (a.split("=", 1) for a in args.augmentation)}
        except ValueError:
            p.error(f"--augmentation takes NAME=WITH,WITHOUT, got {args.augmentation}")
        if any(len(runs) != 2 for runs in args.pairs.values()):
            p.error(f"--augmentation takes NAME=WITH,WITHOUT (two run folders), got {args.augmentation}")
    elif not args.runs:
        p.error("give run folders, or --augmentation NAME=WITH,WITHOUT")
    return args


def main(argv: list[str] | None = None) -> pathlib.Path:
    args = parse_args(argv)
    if args.augmentation is not None:
        out = plot_augmentation(args.pairs, args.out, args.metrics[0], args.smooth)
        print(f"wrote {out}")
        return out
    out = plot_runs(args.runs, args.out, args.metrics, args.labels, args.smooth, args.hlines,
                    args.title)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    try:
        main()
    except (FileNotFoundError, ValueError) as error:
        sys.exit(f"error: {error}")
