"""Pack a training run into a resume bundle to commit, or unpack one to go on with ``--resume``.

A bundle (``rlpack.training.bundle``) is what ``--resume`` needs from a run folder,
with the checkpoint gzip-compressed (lossless), each file under the repository's 5 MiB::

    python recipes/resume_bundle.py pack runs/cut2_k1_b1_mask32
    # -> docs/results/networks/resume/cut2_k1_b1_mask32/ (commit it)
    python recipes/resume_bundle.py unpack docs/results/networks/resume/cut2_k1_b1_mask32
    # -> runs/cut2_k1_b1_mask32/, then the run's own command with --resume
    python recipes/resume_bundle.py start runs/cut2_k1_b1_w128
    # -> docs/results/networks/starts/cut2_k1_b1_w128.pt: the run's network.pt in bfloat16,
    #    the --init-network of a run that goes on with a fresh optimizer (a bundle too large
    #    to commit: the paper's 128x6 net's is about 23 MiB, its start 3 MB)
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from rlpack.training.bundle import pack_bundle, pack_start, read_bundle_checkpoint, unpack_bundle

# ---------------------------------------------------------------- config
BUNDLE_ROOT = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results" / "networks" / "resume"
START_ROOT = BUNDLE_ROOT.parent / "starts"
RUN_ROOT = pathlib.Path("runs")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    pack = sub.add_parser("pack", help="run folder -> bundle")
    pack.add_argument("run_dir", type=pathlib.Path)
    pack.add_argument("--out", type=pathlib.Path, default=None,
                      help=f"bundle folder (default {BUNDLE_ROOT}/RUN_NAME)")
    unpack = sub.add_parser("unpack", help="bundle -> run folder")
    unpack.add_argument("bundle_dir", type=pathlib.Path)
    unpack.add_argument("--run-dir", type=pathlib.Path, default=None,
                        help=f"run folder to create (default {RUN_ROOT}/BUNDLE_NAME)")
    start = sub.add_parser("start", help="run folder -> its network.pt in bfloat16 (an --init-network)")
    start.add_argument("run_dir", type=pathlib.Path)
    start.add_argument("--network", default="network.pt", help="which network file of the run")
    start.add_argument("--out", type=pathlib.Path, default=None,
                       help=f"file to write (default {START_ROOT}/RUN_NAME.pt)")
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        parser.error(str(exc))


def _run(args: argparse.Namespace) -> int:
    if args.command == "pack":
        out = pack_bundle(args.run_dir, args.out or BUNDLE_ROOT / args.run_dir.resolve().name)
        state = read_bundle_checkpoint(out)
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        print(f"packed {args.run_dir} (iteration {state['iteration']}) into {out} ({size / 2**20:.2f} MiB)")
        return 0
    if args.command == "start":
        out = pack_start(args.run_dir / args.network, args.out or START_ROOT / f"{args.run_dir.resolve().name}.pt")
        print(f"wrote {out} ({out.stat().st_size / 2**20:.2f} MiB, bfloat16); go on with\n"
              f"  python recipes/train.py --algo alphabpp --config {args.run_dir}/config.json "
              f"--pretrain-teacher '' --init-network {out} --run-dir NEW_RUN_DIR")
        return 0
    run_dir = unpack_bundle(args.bundle_dir, args.run_dir or RUN_ROOT / args.bundle_dir.resolve().name)
    state = read_bundle_checkpoint(args.bundle_dir)
    print(f"unpacked {args.bundle_dir} into {run_dir} (iteration {state['iteration']}); go on with\n"
          f"  python recipes/train.py --algo {state.get('algorithm', 'ALGO')} --config {run_dir}/config.json "
          f"--run-dir {run_dir} --resume [--iterations N]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
