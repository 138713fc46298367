"""Pack your own boxes (sizes in cm) into your own bin: a plan in cm for one conveyor of boxes.

The boxes arrive in file order (a CSV with columns ``w, l, h`` or a JSON list of
``[w, l, h]``, in cm); the bin is given in cm and the grid by its cell size in cm.
Box sides are rounded up to whole cells, the bin down; a box that cannot fit is
refused with its name. On the shipped sample (40 boxes, a 120 x 100 x 100 cm bin,
10 cm cells)::

    python recipes/own_boxes.py --boxes recipes/data/boxes_cm.csv --bin 120 100 100 --cell 10

Writes ``OUT/plan_cm.json`` (``"unit": "cm"``: per placed box its index in the file,
its size as placed and its front-left-bottom corner, in cm; see
:func:`rlpack.data.plan_in_cm`) and ``OUT/placements.jsonl`` (the same plan in grid
cells, which :func:`rlpack.evaluation.replay_episode` checks before anything is written).
"""

from __future__ import annotations

import argparse
import pathlib

import torch

from rlpack.data import plan_in_cm, read_boxes, to_grid
from rlpack.evaluation import Dataset, evaluate, replay_episode, set_threads, write_json, write_jsonl
from rlpack.policies import BEST_HEURISTIC, POLICIES


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--boxes", default="recipes/data/boxes_cm.csv",
                   help="CSV (columns w, l, h) or JSON box file, sizes in cm (default: %(default)s)")
    p.add_argument("--bin", nargs=3, type=float, default=[120.0, 100.0, 100.0], metavar=("W", "L", "H"),
                   help="bin size in cm (default: 120 100 100)")
    p.add_argument("--cell", type=float, default=10.0, help="grid cell size in cm (default: %(default)s)")
    p.add_argument("--policy", default=BEST_HEURISTIC,
                   help=f"policy name, one of {sorted(POLICIES)} (default: %(default)s)")
    p.add_argument("--buffer-size", type=int, default=3, help="boxes the robot sees (default: %(default)s)")
    p.add_argument("--rotations", type=int, default=1, choices=(0, 1, 5),
                   help="extra orientations: 0, 1 (turn about z) or 5 (all) (default: %(default)s)")
    p.add_argument("--rules", default="paper", help="support rule set (default: %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: %(default)s)")
    p.add_argument("--out", default="outputs/own_boxes", help="output folder (default: %(default)s)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    """Pack the boxes; return the plan in cm (also written to ``OUT/plan_cm.json``)."""
    args = parse_args(argv)
    set_threads(args.threads)
    grid = to_grid(read_boxes(args.boxes), bin_cm=args.bin, cell_cm=args.cell)
    data = Dataset(pathlib.Path(args.boxes).name, [0], [torch.tensor(grid.items)], args.boxes)
    kwargs = {}
    if args.policy == "best":  # its lookahead counts the item types of these boxes
        sides = [s for item in grid.items for s in item]
        kwargs["size_range"] = (min(sides), max(sides))
    result = evaluate(args.policy, data, bin_size=grid.bin_size, buffer_size=args.buffer_size,
                      rotations=args.rotations, rules=args.rules, policy_kwargs=kwargs)
    record = result.episodes[0]
    replay_episode(record)  # raises if the plan breaks a rule
    plan = plan_in_cm(record, grid)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "plan_cm.json", plan)
    write_jsonl(out / "placements.jsonl", [record])
    print(f"{plan['packed_boxes']} of {len(grid.items)} boxes packed, "
          f"{100 * plan['utilization']:.1f}% of the {' x '.join(f'{s:g}' for s in args.bin)} cm bin "
          f"({' x '.join(map(str, grid.bin_size))} cells of {args.cell:g} cm); "
          f"plan in cm: {out / 'plan_cm.json'}")
    return plan


if __name__ == "__main__":
    main()
