"""The GPU check's report: the benchmark figures on the device and on the CPU side by side.

``scripts/gpu_check.sh`` runs the env, MCTS and training benchmarks twice on one
machine (``--device cuda`` and ``--device cpu``, each writing ``<bench>.<side>.json``
into one folder) and times its steps (``steps.tsv``: name, status, seconds, command).
``python -m rlpack.bench.gpu --dir DIR --steps steps.tsv --device cuda --out gpu.json``
then writes one JSON (device name, torch / CUDA versions, each step's status and time,
per benchmark row the two figures and their ratio) and prints one summary table.

Examples:
    >>> rows = side_by_side("env", [{"N": 1, "b": 1, "k": 0, "steps_per_s": 20.0}],
    ...                     [{"N": 1, "b": 1, "k": 0, "steps_per_s": 10.0}])
    >>> rows[0]["setting"], rows[0]["device"], rows[0]["cpu"], rows[0]["ratio"]
    ('N=1 b=1 k=0', 20.0, 10.0, 2.0)
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib

from rlpack.atomic import write_json
from rlpack.bench.device import bench_device, device_info

#: per benchmark: the keys naming a row, and the figures compared
BENCHES = {
    "env": (("N", "b", "k"), ("steps_per_s",)),
    "mcts": (("part", "oracle", "N", "b", "k"), ("simulations_per_s",)),
    "train": (("net", "precision"), ("supervised_samples_per_s", "rl_updates_per_min",
                                    "search_decisions_per_s")),
}


def side_by_side(bench: str, device_rows: list[dict], cpu_rows: list[dict]) -> list[dict]:
    """One row per (setting, figure): the device's figure, the CPU's, device / CPU."""
    keys, figures = BENCHES[bench]
    name = lambda row: " ".join(f"{k}={row[k]}" for k in keys if k in row)  # noqa: E731
    cpu = {name(r): r for r in cpu_rows}
    out = []
    for row in device_rows:
        other = cpu.get(name(row), {})
        for figure in figures:
            a, b = row.get(figure), other.get(figure)
            out.append({"bench": bench, "setting": name(row), "figure": figure, "device": a,
                        "cpu": b, "ratio": a / b if a is not None and b else None})
    return out


def read_steps(path: pathlib.Path) -> list[dict]:
    """``steps.tsv`` lines ``name<TAB>status<TAB>seconds<TAB>command`` as dicts."""
    steps = []
    for line in path.read_text().splitlines():
        if line.strip():
            name, status, seconds, command = (line.split("\t") + ["", "", ""])[:4]
            steps.append({"step": name, "status": status, "seconds": float(seconds or 0),
                          "command": command})
    return steps


def report(folder: pathlib.Path, steps: list[dict], device: str) -> dict:
    """The report's JSON: device facts, steps, side-by-side figures (missing files: no rows)."""
    figures, sources = [], {}
    for bench in BENCHES:
        sides = {}
        for side in ("device", "cpu"):
            path = folder / f"{bench}.{side}.json"
            if path.exists():
                sides[side] = json.loads(path.read_text())
                sources[f"{bench}.{side}"] = {k: v for k, v in sides[side].items() if k != "results"}
        if "device" in sides:
            figures += side_by_side(bench, sides["device"]["results"],
                                    sides.get("cpu", {}).get("results", []))
    return {"check": "scripts/gpu_check.sh", **device_info(device), "cpu_count": os.cpu_count(),
            "steps": steps, "figures": figures, "sources": sources}


def format_table(data: dict) -> str:
    """The summary: every step's status and time, then every figure on both sides."""
    lines = [f"GPU check on {data['device_name']} ({data['device']}; torch {data['torch']}, "
             f"CUDA {data['cuda']})", "", f"{'step':<22} {'status':<8} {'seconds':>8}"]
    lines += [f"{s['step']:<22} {s['status']:<8} {s['seconds']:>8.1f}" for s in data["steps"]]
    lines += ["", f"{'bench':<6} {'setting':<36} {'figure':<26} {data['device']:>12} "
                  f"{'cpu':>12} {'ratio':>7}"]
    fmt = lambda v: "-" if v is None else f"{v:,.1f}"  # noqa: E731
    for f in data["figures"]:
        ratio = "-" if f["ratio"] is None else f"{f['ratio']:.2f}x"
        lines.append(f"{f['bench']:<6} {f['setting']:<36} {f['figure']:<26} {fmt(f['device']):>12} "
                     f"{fmt(f['cpu']):>12} {ratio:>7}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=pathlib.Path, required=True,
                        help="folder of <bench>.device.json and <bench>.cpu.json")
    parser.add_argument("--steps", type=pathlib.Path, required=True, help="the script's steps.tsv")
    parser.add_argument("--device", default="cuda", help="the device the check ran on")
    parser.add_argument("--out", type=pathlib.Path, required=True, help="the report JSON")
    args = parser.parse_args(argv)
    bench_device(parser, args.device)
    data = report(args.dir, read_steps(args.steps), args.device)
    write_json(args.out, data)
    print(format_table(data))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
