"""Sweep a search setting of a cell's non-oracle MCTS on held-out generated sequences.

Settings are chosen here, never on Zhao's test files: the sequences come from the cell's
generator under a seed that neither training (seed 0 and up, held-out 1000003) nor the
tables use. Each setting is paired against the cell's network alone on the same
sequences; the search is the one of ``recipes/cell_results.py --simulations``::

    python recipes/search_sweep.py --cell cut2_k0_b1 --prior-temperature 1,3 --num 60

prints, per setting, the search's utilisation and its paired difference against the
network (mean ± standard error, wins / ties / losses) and the minutes it took.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import CELLS, cell_env, item_model, search_kwargs  # noqa: E402

from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads  # noqa: E402

HELD_OUT_SEED = 424242


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell", required=True, choices=list(CELLS))
    p.add_argument("--prior-temperature", default="1", help="comma-separated values of T")
    p.add_argument("--simulations", type=int, default=100)
    p.add_argument("--num", type=int, default=60, help="generated sequences")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    set_threads(args.threads)
    cell = CELLS[args.cell]
    temperatures = [float(t) for t in args.prior_temperature.split(",")]
    env = cell_env(cell)
    data = load_dataset(cell.data, 1, args.num, seed=args.seed)
    alone = evaluate("network", data, policy_kwargs={"checkpoint": str(cell.network_path)}, **env)
    print(f"{cell.name} network alone: {100 * alone.summary()['mean']['utilization']:.1f}%", flush=True)
    items = item_model(cell, "training")
    for temperature in temperatures:
        start = time.perf_counter()
        search = evaluate("mcts", data, policy_kwargs=search_kwargs(
            cell, cell.network_path, args.simulations, items, prior_temperature=temperature), **env)
        d = paired_difference(search, alone)
        print(f"{cell.name} T={temperature:g}: {100 * search.summary()['mean']['utilization']:.1f}%, "
              f"vs network {100 * d['mean']:+.2f} ± {100 * d['stderr']:.2f} "
              f"({d['wins']} / {d['ties']} / {d['losses']}), "
              f"{(time.perf_counter() - start) / 60:.1f} min", flush=True)


if __name__ == "__main__":
    main()
