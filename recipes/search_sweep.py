"""Sweep search settings of a cell's non-oracle MCTS on held-out generated sequences.

Settings are chosen here, never on Zhao's test files: the sequences come from the cell's
generator under a seed that neither training (seed 0 and up, held-out 1000003) nor the
tables use. Each setting is paired against the cell's network alone on the same
sequences; the search is the one of ``recipes/cell_results.py --simulations``, with the
setting's :class:`~rlpack.planners.MCTS` arguments on top::

    python recipes/search_sweep.py --cell cut2_k0_b1 --num 60 \\
        --set "" --set prior_temperature=3 \\
        --set root_selection=halving,considered_actions=4,q_scale=100

(``""`` is the tables' own search; ``item_model=tails`` draws the unseen items from
another model of ``cell_results.ITEM_MODELS`` than the tables' training frequencies).
It prints, per setting, the search's utilisation and its paired difference against the
network (mean ± standard error, wins / ties / losses) and the minutes it took, and
merges each into ``--out`` (default ``docs/studies/search_sweep.json``, keyed by cell,
setting, simulations, sequences, seed).
"""

from __future__ import annotations

import argparse
import ast
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import CELLS, cell_env, file_digest, item_model, search_kwargs  # noqa: E402

from rlpack.atomic import merge_row  # noqa: E402
from rlpack.cli import optional_path  # noqa: E402
from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads  # noqa: E402

HELD_OUT_SEED = 424242
OUT = pathlib.Path("docs/studies/search_sweep.json")


def parse_setting(text: str) -> dict:
    """``"a=1,b=halving"`` -> ``{"a": 1, "b": "halving"}`` (values as Python literals, else strings).

    Examples:
        >>> parse_setting("root_selection=halving,q_scale=100")
        {'root_selection': 'halving', 'q_scale': 100}
        >>> parse_setting("")
        {}
    """
    setting = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"a setting is KEY=VALUE[,KEY=VALUE...], got {part!r} in {text!r}")
        try:
            setting[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            setting[key.strip()] = value.strip()
    return setting


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell", required=True, choices=list(CELLS))
    p.add_argument("--set", dest="settings", action="append", default=None,
                   help='MCTS arguments "KEY=VALUE,..." (repeat for more settings; "" = the tables\')')
    p.add_argument("--simulations", type=int, default=100)
    p.add_argument("--num", type=int, default=60, help="generated sequences")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=optional_path, default=OUT, help="results file ('' = none)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    settings = [(text, parse_setting(text)) for text in (args.settings or [""])]
    set_threads(args.threads)
    cell = CELLS[args.cell]
    env = cell_env(cell)
    data = load_dataset(cell.data, 1, args.num, seed=args.seed)
    alone = evaluate("network", data, policy_kwargs={"checkpoint": str(cell.network_path)}, **env)
    print(f"{cell.name} network alone: {100 * alone.summary()['mean']['utilization']:.1f}%", flush=True)
    digest = file_digest(cell.network_path)
    for text, setting in settings:
        start = time.perf_counter()
        items = item_model(cell, setting.get("item_model", "training"))
        mcts = {k: v for k, v in setting.items() if k != "item_model"}
        search = evaluate("mcts", data, policy_kwargs=search_kwargs(
            cell, cell.network_path, args.simulations, items, **mcts), **env)
        d = paired_difference(search, alone)
        minutes = (time.perf_counter() - start) / 60
        print(f"{cell.name} [{text or 'tables'}]: {100 * search.summary()['mean']['utilization']:.1f}%, "
              f"vs network {100 * d['mean']:+.2f} ± {100 * d['stderr']:.2f} "
              f"({d['wins']} / {d['ties']} / {d['losses']}), {minutes:.1f} min", flush=True)
        if args.out is not None:
            record(args.out, {"cell": cell.name, "setting": setting, "simulations": args.simulations,
                              "sequences": f"{args.num} generated {cell.data}, seed {args.seed}",
                              "network": str(cell.network_path),
                              "network_sha256": digest,
                              "network_alone": alone.summary()["mean"]["utilization"],
                              "search": search.summary()["mean"]["utilization"],
                              "search_minus_network": d, "minutes": round(minutes, 1)})


def record(path: pathlib.Path, row: dict) -> None:
    """Merge ``row`` into the results file (the same cell, setting, budget, sequences and
    network file replace; a network committed later at the same path gets rows of its own)."""
    merge_row(path, row, ("cell", "setting", "simulations", "sequences", "network", "network_sha256"),
              "recipes/search_sweep.py: search settings on held-out generated sequences, paired "
              "against the cell's network alone")  # under a lock: sweeps may run side by side


if __name__ == "__main__":
    main()
