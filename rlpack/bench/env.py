"""Benchmark: env-steps per second through ``PackingEnv.step`` (mask included).

Run ``python -m rlpack.bench.env`` (``--quick`` for a short run). For each batch
size N in {1, 64, 1024} and (b, k) in {(1, 0), (3, 1)} it steps RS episodes
with a cheap feasible policy (the first feasible action), resets when every row
is done, and counts only the steps of live rows. Figures go to stdout and to
``docs/bench/env.json`` (written atomically).

``--bins 10,20,32,64,100`` runs the same grid for square bins of those sides (items
scaled to the bin, :func:`rlpack.data.resolve_size_range`) and writes
``docs/bench/env_scaling.json`` instead: per bin the figures, the ratio to 10x10 and
the mask work models (``W*L*E[w*l]`` cells read per item orientation by the direct
kernel, ``W*L`` by the sliding window of :mod:`rlpack.envs.window`), plus the direct
kernel alone at N=1024, (b, k) = (1, 0) up to 64x64, to show what the window saves.

``--device cuda`` steps the env there (the torch mask backend); it needs ``--out`` (the
committed ``env.json`` holds the CPU figures; ``scripts/gpu_check.sh`` writes both sides
to ``docs/bench/gpu.json``).

Reference points (issue 2): Zhao et al.'s numpy env ~2,300 steps/s (one env);
the seed paper's Python simulator 0.13 ms a step. Targets on a 2-core CPU:
>= 100,000 steps/s at N=1024 for (1, 0), >= 30,000 for (3, 1), < 0.5 ms a step
at N=1.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

import torch
from torchrl.envs.utils import step_mdp

from rlpack.atomic import write_json
from rlpack.bench.device import bench_device, device_info, synchronize
from rlpack.data import resolve_size_range
from rlpack.envs import PackingEnv, core

CONFIGS = [(1, 0), (3, 1)]
BATCHES = [1, 64, 1024]


def measure(batch: int, buffer_size: int, rotations: int, seconds: float, backend: str = "auto",
            bin_size: tuple[int, int, int] = (10, 10, 10), device: str = "cpu") -> dict:
    """Step one config for about ``seconds``; return steps/s and ms per batched step."""
    env = PackingEnv(batch_size=batch, bin_size=bin_size, buffer_size=buffer_size, rotations=rotations,
                     generator="rs", seed=0, backend=backend, device=device)
    td = env.reset()
    for _ in range(3):  # warm-up (numba compile, allocator)
        td["action"] = td["action_mask"].long().argmax(-1)
        td = step_mdp(env.step(td))
    live_steps = calls = 0
    busy = 0.0
    while busy < seconds:
        if td["done"].all():
            td = env.reset()
        td["action"] = td["action_mask"].long().argmax(-1)
        live = int((~td["done"]).sum())
        start = time.perf_counter()
        td = step_mdp(env.step(td))
        synchronize(device)
        busy += time.perf_counter() - start
        live_steps += live
        calls += 1
    return {"N": batch, "b": buffer_size, "k": rotations, "backend": backend, "bin": list(bin_size),
            "steps_per_s": live_steps / busy, "ms_per_step_call": 1e3 * busy / calls}


def mask_work(side: int) -> dict:
    """Cells the mask reads per item orientation, by kernel, for a ``side``-cube bin."""
    lo, hi = resolve_size_range(None, (side, side, side))
    mean_area = ((lo + hi) / 2) ** 2  # E[w] E[l], sides uniform and independent (RS)
    return {"size_range": [lo, hi], "cells_kernel": side * side * mean_area,
            "window_kernel": side * side}


def scaling(bins: list[int], seconds: float, backend: str) -> dict:
    """The grid of :func:`measure` for each square bin, with ratios to the first bin."""
    rows, direct = [], []
    print(f"{'bin':>5} {'N':>5} {'b':>2} {'k':>2} {'steps/s':>12} {'ms/step':>9}")
    for side in bins:
        size = (side, side, side)
        for b, k in CONFIGS:
            for n in BATCHES:
                row = measure(n, b, k, seconds, backend, size)
                rows.append(row)
                print(f"{side:>5} {n:>5} {b:>2} {k:>2} {row['steps_per_s']:>12,.0f} "
                      f"{row['ms_per_step_call']:>9.3f}", flush=True)
        if side <= 64:  # the direct kernel alone (the window switched off), N=1024, (1, 0)
            saved, core.WINDOW_MIN_AREA = core.WINDOW_MIN_AREA, 1 << 62
            try:
                row = measure(1024, 1, 0, seconds, backend, size)
            finally:
                core.WINDOW_MIN_AREA = saved
            direct.append(row)
            print(f"{side:>5} {1024:>5}  1  0 {row['steps_per_s']:>12,.0f} "
                  f"{row['ms_per_step_call']:>9.3f}  (direct kernel only)", flush=True)
    base = {(r["N"], r["b"], r["k"]): r for r in rows if r["bin"][0] == bins[0]}
    for r in rows:
        r["throughput_vs_first_bin"] = r["steps_per_s"] / base[(r["N"], r["b"], r["k"])]["steps_per_s"]
    work = {side: mask_work(side) for side in bins}
    for r in rows + direct:
        w, w0 = work[r["bin"][0]], work[bins[0]]
        r["cells_work_vs_first_bin"] = w["cells_kernel"] / w0["cells_kernel"]
        r["window_work_vs_first_bin"] = w["window_kernel"] / w0["window_kernel"]
    return {"results": rows, "direct_kernel_only": direct,
            "mask_work": {str(s): w for s, w in work.items()}}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per config")
    parser.add_argument("--quick", action="store_true", help="0.5 s per config")
    parser.add_argument("--backend", default="auto", choices=["auto", "numba", "torch"])
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (default 1, as the recipes; small ops contend)")
    parser.add_argument("--bins", default=None,
                        help="comma-separated square bin sides, e.g. 10,20,32,64,100 (writes env_scaling.json)")
    parser.add_argument("--note", default="", help="free text stored with the figures (machine load, ...)")
    parser.add_argument("--out", default=None, help="default docs/bench/env.json (env_scaling.json with --bins)")
    parser.add_argument("--device", default="cpu", help="where the env steps (default cpu)")
    args = parser.parse_args(argv)
    device = bench_device(parser, args.device)
    if device.type != "cpu" and (args.out is None or args.bins):
        parser.error(f"--device {args.device} needs --out (docs/bench/env.json holds the CPU "
                     "figures) and runs without --bins")
    seconds = 0.5 if args.quick else args.seconds
    torch.set_num_threads(args.threads)
    docs = pathlib.Path(__file__).resolve().parents[2] / "docs/bench"
    meta = {"seconds_per_config": seconds, "torch_threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(), "machine": platform.machine(),
            "python": platform.python_version(), "torch": torch.__version__, "note": args.note}
    if args.bins:
        bins = [int(v) for v in args.bins.split(",")]
        out = pathlib.Path(args.out or docs / "env_scaling.json")
        data = scaling(bins, seconds, args.backend)
        write_json(out, {"benchmark": "PackingEnv.step with mask at growing square bins, RS sequences "
                                      "with item sides scaled to the bin, first-feasible policy",
                         "command": "python -m rlpack.bench.env --bins " + args.bins, **meta,
                         "load_average_at_end": list(os.getloadavg()), **data})
        print(f"wrote {out}")
        return
    rows = []
    print(f"{'N':>5} {'b':>2} {'k':>2} {'steps/s':>12} {'ms/step':>9}")
    for b, k in CONFIGS:
        for n in BATCHES:
            row = measure(n, b, k, seconds, args.backend, device=str(device))
            rows.append(row)
            print(f"{n:>5} {b:>2} {k:>2} {row['steps_per_s']:>12,.0f} {row['ms_per_step_call']:>9.3f}")
    extra = {} if device.type == "cpu" else device_info(device)  # (the CPU file as it was)
    write_json(pathlib.Path(args.out or docs / "env.json"), {**extra,
        "benchmark": "PackingEnv.step with mask, RS sequences, first-feasible policy",
        "command": "python -m rlpack.bench.env", "seconds_per_config": seconds,
        "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
        "load_average_at_end": list(os.getloadavg()),
        "machine": platform.machine(), "python": platform.python_version(),
        "torch": torch.__version__, "results": rows,
    })
    print(f"wrote {args.out or docs / 'env.json'}")


if __name__ == "__main__":
    main()
