"""Each cell's committed network against ``best`` on many fresh generated sequences.

Zhao's 100 test sequences hide differences under about two points; this is the larger
second set beside them: ``--num`` sequences from the cell's own generator under a seed
that neither training (seed 0 and up, held-out 1000003), selection nor the tables use,
the network greedy and non-oracle, paired against the ``best`` heuristic on the same
sequences::

    python recipes/generated_check.py                       # all cells, 3,000 sequences each
    python recipes/generated_check.py --cells cut2_k0_b1 --num 500 --seed 91000021

It prints one line per cell (network, ``best``, the paired difference ± its standard
error, wins / ties / losses) and merges each cell's figures into ``--out`` (default
``docs/studies/generated_check.json``, keyed by cell, sequences and network digest).
A measurement only: nothing here picks a network or a setting.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import CELLS, cell_env, file_digest  # noqa: E402

from rlpack.atomic import merge_row  # noqa: E402
from rlpack.cli import optional_path  # noqa: E402
from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads  # noqa: E402

SEED = 91000011
OUT = pathlib.Path("docs/studies/generated_check.json")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
    p.add_argument("--num", type=int, default=3000, help="generated sequences per cell")
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=optional_path, default=OUT, help="results file ('' = none)")
    args = p.parse_args(argv)
    if args.num < 2:
        p.error(f"--num must be at least 2 (a paired standard error), got {args.num}")
    return args


def check_cell(name: str, num: int, seed: int) -> dict:
    """The cell's network and ``best`` on ``num`` generated sequences (``seed``), paired."""
    cell = CELLS[name]
    env = cell_env(cell)
    data = load_dataset(cell.data, 1, num, seed=seed)
    network = evaluate("network", data, policy_kwargs={"checkpoint": str(cell.network_path)}, **env)
    best = evaluate("best", data, **env)
    return {"cell": name, "sequences": f"{num} generated {cell.data}, seed {seed}",
            "network": str(cell.network_path), "network_sha256": file_digest(cell.network_path),
            "network_utilization": network.summary()["mean"]["utilization"],
            "best_utilization": best.summary()["mean"]["utilization"],
            "network_minus_best": paired_difference(network, best)}


def record(path: pathlib.Path, row: dict) -> None:
    """Merge ``row`` into the results file (the same cell, sequences and network replace)."""
    merge_row(path, row, ("cell", "sequences", "network_sha256"),
              "recipes/generated_check.py: each cell's committed network against best on fresh "
              "generated sequences, paired")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    set_threads(args.threads)
    for name in args.cells:
        row = check_cell(name, args.num, args.seed)
        d = row["network_minus_best"]
        print(f"{name}: network {100 * row['network_utilization']:.1f}%, best "
              f"{100 * row['best_utilization']:.1f}%, paired {100 * d['mean']:+.2f} ± "
              f"{100 * d['stderr']:.2f} ({d['wins']} / {d['ties']} / {d['losses']}) on "
              f"{row['sequences']}", flush=True)
        if args.out is not None:
            record(args.out, row)


if __name__ == "__main__":
    main()
