"""How well a cell's value file ranks the placements a search compares, against its network.

A search picks among the network's top placements by its leaves' scores, so what decides
whether it can beat the network is whether those scores rank siblings better than the
network's own choice does. This measures it directly, with no search: on ``--groups``
fresh generated sequences of the cell (a seed nothing else spends) each episode is played
``--considered`` times, copy ``k`` taking the network's ``k``-th choice at one decision
drawn in ``[0, --depart-within)`` and its argmax elsewhere, so the copies share their
future and their outcomes differ by that decision alone
(:func:`rlpack.algorithms.value_fit.sibling_groups`). For each value file it prints
(:func:`~rlpack.algorithms.value_fit.sibling_error`) the share of the copies' outcome
differences the value's differences explain, how often the value's best copy is a best
one, how often the network's choice (copy 0) is, and the paired difference of the two::

    python recipes/sibling_ranking.py --cells cut1_k0_b1 rs_k0_b1
    python recipes/sibling_ranking.py --cells cut1_k0_b1 --values docs/results/networks/values/cut1_k0_b1_15k.pt

Each (cell, value file, groups) row is merged into ``--out`` (default
``docs/studies/sibling_ranking.json``). A measurement only: it picks nothing.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipes

from cell_results import CELLS, VALUE_DIR, file_digest  # noqa: E402
from fit_value import CONSIDERED, DEPART_WITHIN, sibling_episodes  # noqa: E402

from rlpack.algorithms.value_fit import sibling_error  # noqa: E402
from rlpack.atomic import merge_row  # noqa: E402
from rlpack.cli import optional_path  # noqa: E402
from rlpack.evaluation import set_threads  # noqa: E402
from rlpack.models import load_network, load_value_network, observation_keys  # noqa: E402

SEED = 92000011
OUT = pathlib.Path("docs/studies/sibling_ranking.json")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", nargs="+", required=True, choices=list(CELLS))
    p.add_argument("--values", nargs="*", type=pathlib.Path, default=[],
                   help="value files to measure (default: each cell's values/CELL.pt)")
    p.add_argument("--groups", type=int, default=500, help="generated sequences, one group each")
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--depart-within", type=int, default=DEPART_WITHIN)
    p.add_argument("--considered", type=int, default=CONSIDERED)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=optional_path, default=OUT, help="results file ('' = none)")
    args = p.parse_args(argv)
    if args.groups < 2 or args.depart_within < 1 or args.considered < 2:
        p.error("need --groups >= 2, --depart-within >= 1 and --considered >= 2")
    if args.values and len(args.cells) != 1:
        p.error("--values measures files of one cell: give one --cells")
    return args


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    set_threads(args.threads)
    rows = []
    for name in args.cells:
        cell = CELLS[name]
        net = load_network(cell.network_path)
        groups, _ = sibling_episodes(cell, net, observation_keys(net), 0, args.groups, args.seed,
                                     args.depart_within, args.considered)
        for path in args.values or [VALUE_DIR / f"{name}.pt"]:
            error = sibling_error(load_value_network(path), groups)
            print(f"{name} {path}: differences explained {error['explained']:.3f}; best copy "
                  f"{error['best_agrees']:.3f} (value) vs {error['network_agrees']:.3f} (network), "
                  f"{error['agrees_minus_network']:+.3f} ± {error['agrees_minus_network_stderr']:.3f} "
                  f"({int(error['groups'])} groups)", flush=True)
            row = {"cell": name, "value": str(path), "value_sha256": file_digest(path),
                   "network": str(cell.network_path), "network_sha256": file_digest(cell.network_path),
                   "groups": f"{args.groups} generated {cell.data}, seed {args.seed}",
                   "depart_within": args.depart_within, "considered": args.considered, **error}
            rows.append(row)
            if args.out is not None:
                merge_row(args.out, row, ("cell", "value", "value_sha256", "network_sha256", "groups",
                                          "depart_within", "considered"),
                          "recipes/sibling_ranking.py: how a value file ranks the network's top "
                          "placements against the network's own choice")
    return rows


if __name__ == "__main__":
    main()
