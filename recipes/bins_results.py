"""Measure policies on larger bins (issue 18): generated CUT-1 / CUT-2 / RS, paired against ``best``.

Item sides scale with the bin (``rlpack.data.resolve_size_range``: 2..5 at 10 is 4..10
at 20 and 6..16 at 32), so the data sets are the 10x10x10 ones at a finer resolution.
Each policy runs on the same generated sequences as ``best``; a row stores per data set
the utilisation, its standard error and the paired difference against ``best`` (mean,
standard error, wins / ties / losses; ``rlpack.evaluation.paired_difference``). A network
trained at 10x10 acts zero-shot: its conv trunk and policy head move to the bin
(``load_network(path, bin_size=...)``). Rows go to ``docs/results/bins_WxLxH.json``
and ``docs/results.md`` is re-rendered (its "Larger bins" section). A network row is
merged: scoring another data set under the same ``--label`` adds its cell (each cell
keeps its checkpoint and command) and keeps the others::

    python recipes/bins_results.py --bin 20,20,20 --num 200
    python recipes/bins_results.py --bin 32,32,32 --num 200 \\
        --checkpoint docs/results/networks/cut1_k0_b1.pt --label "network 64x6 (CUT-1 10x10, zero-shot)"
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from results_table import DATASETS, RESULTS_DIR, render_markdown, update_rows  # noqa: E402

from rlpack.atomic import write_text  # noqa: E402
from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads  # noqa: E402
from rlpack.policies import HEURISTICS  # noqa: E402

BASELINE = "best"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bin", default="20,20,20", help="W,L,H in cells")
    p.add_argument("--num", type=int, default=200, help="generated sequences per data set")
    p.add_argument("--first", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--datasets", default=",".join(DATASETS))
    p.add_argument("--policies", default=",".join(HEURISTICS),
                   help="heuristic names (ignored with --checkpoint)")
    p.add_argument("--checkpoint", action="append", default=[],
                   help="network checkpoint(s) to act zero-shot; 'DATA=PATH' picks one per data set")
    p.add_argument("--label", default=None, help="method name of the --checkpoint row")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--results-dir", default=str(RESULTS_DIR),
                   help="rows folder; results.md is written next to it")
    return p.parse_args(argv)


def _cell(result, baseline) -> dict:
    s = result.summary()
    cell = {"packed_items": s["mean"]["packed_items"], "utilization": s["mean"]["utilization"],
            "stderr_utilization": s["stderr"]["utilization"], "episodes": s["episodes"],
            "wall_time_s": result.wall_time}
    if baseline is not None:
        cell["paired_vs_best"] = paired_difference(result, baseline)
    return cell


def _checkpoints(specs: list[str], datasets: list[str]) -> dict[str, str]:
    """``data -> checkpoint``: one path for every data set, or ``DATA=PATH`` entries."""
    if len(specs) == 1 and "=" not in specs[0]:
        return {d: specs[0] for d in datasets}
    picked = dict(s.split("=", 1) for s in specs)
    missing = sorted(set(datasets) - set(picked))
    if missing:
        raise SystemExit(f"--checkpoint: no network for {missing} (give DATA=PATH for each)")
    return picked


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    set_threads(args.threads)
    bin_size = tuple(int(v) for v in args.bin.split(","))
    datasets = args.datasets.split(",")
    nets = _checkpoints(args.checkpoint, datasets) if args.checkpoint else {}
    policies = ["network"] if nets else args.policies.split(",")
    command = "python recipes/bins_results.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    rows = {p: {} for p in policies}
    for name in datasets:
        data = load_dataset(name, args.first, args.num, seed=args.seed, bin_size=bin_size)
        baseline = evaluate(BASELINE, data, bin_size=bin_size)
        for policy in policies:
            kwargs = {"checkpoint": nets[name]} if policy == "network" else None
            start = time.perf_counter()
            result = baseline if policy == BASELINE else evaluate(policy, data, bin_size=bin_size,
                                                                  policy_kwargs=kwargs)
            rows[policy][name] = _cell(result, None if policy == BASELINE else baseline)
            if kwargs:
                rows[policy][name].update(policy_kwargs=kwargs, command=command)
            gap = rows[policy][name].get("paired_vs_best", {})
            print(f"  {policy:14s} {DATASETS[name]:6s} {100 * rows[policy][name]['utilization']:5.1f}%  "
                  f"vs best {100 * gap.get('mean', 0.0):+5.1f} ± {100 * gap.get('stderr', 0.0):.1f}  "
                  f"({time.perf_counter() - start:.0f} s)", flush=True)
    W, L, H = bin_size
    out = [{"method": args.label if nets and args.label else policy, "source": "measured (rlpack)",
            "rotations": 0, "buffer_size": 1, "rules": "paper", "bin": list(bin_size),
            "cells": cells, "policy": policy,
            "protocol": f"generated {', '.join(datasets)} (seed {args.seed}), sequences "
                        f"{args.first}..{args.first + args.num - 1}, item sides scaled to the bin",
            "command": command} for policy, cells in rows.items()]
    results = pathlib.Path(args.results_dir)
    path = results / f"bins_{W}x{L}x{H}.json"
    update_rows(path, out, f"{W}x{L}x{H} bins (generated data)",
                f"heuristics and networks (10x10-trained zero-shot, or fine-tuned at the size: "
                f"the row says) at a {W}x{L}x{H} bin; "
                f"paired against best on the same sequences",
                merge=bool(nets))  # a network row gains data sets one run at a time
    write_text(results.parent / "results.md", render_markdown(results))
    print(f"wrote {path} and {results.parent / 'results.md'}")


if __name__ == "__main__":
    main()
