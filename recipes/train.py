"""Train a packing policy with any registered algorithm: ``--algo NAME`` plus that algorithm's flags.

Every algorithm of :data:`rlpack.algorithms.ALGORITHMS` runs through the same loop
(:func:`rlpack.training.train`): same env flags, same networks, checkpoints at
``RUN_DIR/checkpoint.pt`` (``--resume`` continues a killed run), the policy network
at ``RUN_DIR/network.pt``, CSV logs under ``RUN_DIR/csv/`` and wandb (offline) logs.
Defaults sit at the top of each algorithm's module (``rlpack/algorithms/*.py``);
``--config FILE.yaml`` sets fields too, and flags win over both.

    python recipes/train.py --help                  # the algorithms
    python recipes/train.py --algo acktr --help     # every flag of one, with defaults
    python recipes/train.py --algo acktr --data cut1 --eval-data cut1 --run-dir runs/acktr_cut1
    python recipes/train.py --algo ppo --iterations 2 --run-dir runs/smoke --wandb disabled
    python recipes/train.py --algo acktr --collector ray --workers 2   # on Ray (docs/distributed.md)

Without ``--run-dir`` the run goes to ``runs/<algo>_<data>``. Evaluate a run's network::

    python recipes/evaluate.py --policy network --checkpoint runs/acktr_cut1/network.pt \\
        --data zhao:cut1 --first 1 --num 100 --buffer-size 1 --rotations 0
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import torch

from rlpack.algorithms import ALGORITHMS, make_algorithm
from rlpack.cli import check_device, check_output_dir
from rlpack.training import CommonConfig, train
from rlpack.training.config import build_parser, config_from_args

DEFAULT_RUN_DIR = CommonConfig.run_dir


def _algorithms_text() -> str:
    width = max(len(name) for name in ALGORITHMS)
    return "algorithms:\n" + "\n".join(f"  {name.ljust(width)}  {spec.description}"
                                       for name, spec in ALGORITHMS.items())


def parse_args(argv: list[str] | None = None) -> tuple[str, CommonConfig]:
    """``(algorithm name, its config)`` from the command line.

    Raises:
        SystemExit: on ``--help`` or bad flags (argparse's behaviour).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--algo", choices=sorted(ALGORITHMS))
    known, _ = first.parse_known_args(argv)
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_algorithms_text() + "\n\n`--algo NAME --help` lists that algorithm's flags.")
    parser.add_argument("--algo", required=True, choices=sorted(ALGORITHMS),
                        help="training algorithm (see below)")
    if known.algo is None:  # --help without --algo: the list of algorithms only
        parser.parse_args(argv)
        parser.error("--algo is required")
    spec = ALGORITHMS[known.algo]
    build_parser(spec.config, parser)
    args = parser.parse_args(argv)
    cfg = config_from_args(spec.config, args)
    if cfg.run_dir == DEFAULT_RUN_DIR:
        data = pathlib.Path(cfg.data.split(":")[-1]).stem
        cfg.run_dir = f"runs/{known.algo}_{data}"
    return known.algo, cfg


def main(argv: list[str] | None = None) -> dict:
    """Parse, build the algorithm, train; prints and returns the last metrics."""
    name, cfg = parse_args(argv)
    check_device(cfg.device)  # before any work: building the algorithm already takes a while
    check_output_dir(cfg.run_dir, "--run-dir")
    if getattr(cfg, "threads", 0):
        torch.set_num_threads(cfg.threads)
    algo = make_algorithm(name, cfg)
    print(f"{name}: training on {cfg.data} (bin {cfg.bin_size}, b={cfg.buffer_size}, "
          f"k={cfg.rotations}), run dir {cfg.run_dir}, collector {cfg.collector} "
          f"({cfg.workers} worker{'s' if cfg.workers > 1 else ''})", flush=True)
    try:
        metrics = train(algo, cfg)
    finally:  # stops worker processes / Ray actors (and a local Ray runtime the run started)
        close = getattr(algo, "close", None)
        if close is not None:
            close()
    run = pathlib.Path(cfg.run_dir)
    shown = {k: round(v, 4) for k, v in metrics.items() if isinstance(v, float)
             and k.startswith(("eval/", "train/", "loss"))}
    print(f"{name}: {metrics['iteration']} iterations, {algo.frames} frames; {shown}")
    print(f"checkpoint {run / 'checkpoint.pt'}, network {run / 'network.pt'}, "
          f"logs {run / 'csv'}")
    return metrics


if __name__ == "__main__":
    from rlpack.distributed import RayNotInstalledError, WorkerLostError

    try:
        main()
    except (FileExistsError, FileNotFoundError, ValueError, RayNotInstalledError,
            WorkerLostError) as error:
        sys.exit(f"error: {error}")
