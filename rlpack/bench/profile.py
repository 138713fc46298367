"""Profile: where an AlphaBPP training step's time goes once the nets run the fast path.

Run ``python -m rlpack.bench.profile`` (``--quick`` for a short run). It profiles, with
:mod:`cProfile`, the two training stages of the cut1 cell (k=0, b=1, 10x10x10; 64x6 net,
``--precision auto``) that :mod:`rlpack.bench.train` times:

* ``rl``: :meth:`AlphaBPP.rl_iteration` (play 32 sequences greedily and 4 times sampled,
  then the self-critical update);
* ``search``: one collection of the search stage (16 trees, 24 simulations, non-oracle).

Each stage's time is split by who owns it (:data:`OWNERS`): the network's
convolutions, its other layers and ``nn.Module`` calls, the backward pass, the
optimizer, the environment's step and feasibility masks, TorchRL / tensordict
bookkeeping, the search's own code, the rest of rlpack, and everything else. A
function's self time goes to its file's owner; a torch op's or a compiled kernel's to
its caller's (:func:`time_by_owner`), so the shares add up to 100%. cProfile adds a
few microseconds a Python call, so Python-heavy rows read a little higher than they
run; the ``wall_s`` beside each stage is measured without the profiler.

Figures go to stdout and to ``docs/bench/profile.json`` (atomically).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pathlib
import platform
import pstats
import time
from collections.abc import Callable

import torch

from rlpack.algorithms.alphabpp import AlphaBPP
from rlpack.atomic import write_json
from rlpack.bench.train import bench_config, cpu_info
from rlpack.models import resolve_precision

ROOT = pathlib.Path(__file__).resolve().parents[2]
STAGES = ("rl", "search")

# Who owns a piece of exclusive time: the first rule that matches the function's file
# (Python code) or, for a builtin or C function, the file of the code that called it.
OWNERS: tuple[tuple[str, Callable[[str, str], bool]], ...] = (
    ("network: convolutions",
     lambda path, name: "conv" in name and (path == "~" or "/torch/" in path)),
    ("network: backward pass (autograd engine)", lambda path, name: "run_backward" in name),
    ("optimizer and weight average", lambda path, name: "/torch/optim/" in path),
    ("network: other layers and nn.Module calls",
     lambda path, name: "/torch/nn/" in path or "/rlpack/models/" in path),
    ("torchrl and tensordict bookkeeping",  # (before the next: torchrl has envs/ too)
     lambda path, name: "/torchrl/" in path or "/tensordict/" in path),
    ("environment: step and feasibility masks", lambda path, name: "/envs/" in path),
    ("search: tree, selection, backup", lambda path, name: "/rlpack/planners/" in path),
    ("rlpack: play loop, loss, sampling, replay", lambda path, name: "/rlpack/" in path),
    ("other (torch's Python, the interpreter)", lambda path, name: True),
)


def _owner(path: str, name: str) -> str:
    return next(owner for owner, rule in OWNERS if rule(path.replace("\\", "/"), name))


def time_by_owner(stats: pstats.Stats) -> dict[str, float]:
    """Exclusive (self) time of a profile, summed by :data:`OWNERS`, in seconds.

    A Python function's time goes to its file's owner; a builtin's (a torch op, a
    compiled kernel) to the owner of each caller, in the share of its time that caller had. So
    the figures add up to the profile's total, and recursion (nested ``nn.Module``
    calls) counts once.
    """
    out = {owner: 0.0 for owner, _ in OWNERS}
    for (path, _, name), (_, _, tottime, _, callers) in stats.stats.items():
        if path != "~":
            out[_owner(path, name)] += tottime
            continue
        builtin = _owner("~", name)  # a rule on the name alone (convolutions, backward)
        by_caller = sum(c[2] for c in callers.values())
        if builtin != OWNERS[-1][0] or by_caller <= 0:
            out[builtin] += tottime
            continue
        for (caller_path, _, _), (_, _, caller_tt, _) in callers.items():
            out[_owner(caller_path, name)] += tottime * caller_tt / by_caller
    return {k: v for k, v in out.items() if v > 0}


def top_functions(stats: pstats.Stats, n: int = 12) -> list[dict]:
    """The ``n`` functions with the most exclusive time."""
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:n]
    return [{"function": f"{pathlib.Path(path).name}:{line}:{name}" if path != "~" else name,
             "seconds": tottime, "calls": calls}
            for (path, line, name), (_, calls, tottime, _, _) in rows]


def profile_stage(stage: str, repeats: int, **overrides) -> dict:
    """Profile ``repeats`` calls of one stage (after one warm-up call) and time them bare."""
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    precision = overrides.pop("precision", "auto")
    fast = resolve_precision(precision) is not None  # (the search's dtype follows the nets')
    cfg = bench_config(overrides.pop("net_width", 64), "bfloat16" if fast else "float32",
                       rl_iterations=2 * repeats + 2, updates_per_iteration=0, **overrides)
    algo = AlphaBPP(cfg)

    def collect_once() -> None:  # the search stage's tree root: one collector batch
        next(algo._batches)

    run = algo.rl_iteration if stage == "rl" else collect_once
    run()  # warm-up (first-call allocations, oneDNN kernel choice)
    start = time.perf_counter()
    for _ in range(repeats):
        run()
    wall = (time.perf_counter() - start) / repeats
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(repeats):
        run()
    profiler.disable()
    algo.close()
    stats = pstats.Stats(profiler)
    owners = time_by_owner(stats)
    return {"stage": stage, "repeats": repeats, "wall_s": wall,
            "profiled_s": sum(owners.values()) / repeats,
            "share": {k: v / sum(owners.values()) for k, v in
                      sorted(owners.items(), key=lambda kv: -kv[1])},
            "top_functions": top_functions(stats)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one call per stage")
    parser.add_argument("--stages", default=",".join(STAGES),
                        help="comma-separated, of %(default)s")
    parser.add_argument("--precision", default="auto",
                        help="auto | float32 | bfloat16 (default auto)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=pathlib.Path, default=ROOT / "docs/bench/profile.json")
    args = parser.parse_args(argv)
    stages = args.stages.split(",")
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        parser.error(f"--stages: unknown {unknown}, choose from {STAGES}")
    try:
        dtype = resolve_precision(args.precision)
    except ValueError as error:
        parser.error(f"--precision: {error}")
    torch.set_num_threads(args.threads)
    rows = []
    for stage in stages:
        row = profile_stage(stage, 1 if args.quick else 3, precision=args.precision)
        rows.append(row)
        print(f"\n{stage}: {row['wall_s']:.3f} s a call without the profiler, "
              f"{row['profiled_s']:.3f} s with it")
        for owner, share in row["share"].items():
            print(f"  {100 * share:5.1f}%  {owner}")
        print("  most self time: " + ", ".join(f"{r['function']} {r['seconds']:.2f} s"
                                              for r in row["top_functions"][:5]))
    write_json(args.out, {
        "benchmark": "where an AlphaBPP training step's time goes (cProfile, self time by owner), "
                     "cut1 cell (k=0, b=1, 10x10x10), 64x6 net",
        "command": "python -m rlpack.bench.profile" + (" --quick" if args.quick else ""),
        "precision": args.precision, "autocast": str(dtype) if dtype else "none (float32)",
        "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()), "python": platform.python_version(),
        "torch": torch.__version__, **cpu_info(), "stages": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
