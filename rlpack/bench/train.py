"""Benchmark: the AlphaBPP training stages in float32 against the fast path, in one run.

Run ``python -m rlpack.bench.train`` (``--quick`` for a short run). For the campaign's
64x6 nets and the paper's 128x6 nets, on the cut1 cell (k=0, b=1, 10x10x10) of
:mod:`rlpack.algorithms.cells`, each timed in float32 and in the fast path
(``precision="bfloat16"``: autocast + channels-last, see :mod:`rlpack.models.precision`):

* supervised: samples/s of :func:`~rlpack.algorithms.imitation.fit_policy` (one epoch,
  batch 256) over first-fit moves on training sequences;
* RL stage: updates/min of :meth:`AlphaBPP.rl_iteration` (32 sequences, 1 greedy +
  4 sampled episodes each: the play and the update);
* search: searched decisions/s of the search loop's collection (non-oracle, 24
  simulations, greedy network rollouts: the campaign's stage 3), 16 trees.

``--curve`` adds the paired check that the fast path does not learn worse: the
same RL stage from the same supervised network (``--curve-start``), same seeds and
sequences, in both precisions, scored greedily in float32 on 200 held-out generated
sequences every ``--curve-every`` updates.

Figures go to stdout and to ``docs/bench/train.json`` (atomically) with the thread
count and load average (this 2-core machine is shared: the other core usually runs a
training, which slows both columns alike).

``--device cuda`` runs the nets, the RL stage and the search there (the supervised
stage's teacher moves are still played on the CPU: only the fit is timed). It needs
``--out`` (``scripts/gpu_check.sh`` writes both sides to ``docs/bench/gpu.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import platform
import time

import torch

from rlpack.algorithms.alphabpp import AlphaBPP, AlphaBPPConfig
from rlpack.algorithms.cells import cell_config
from rlpack.algorithms.common import make_env
from rlpack.algorithms.imitation import fit_policy, teacher_steps
from rlpack.atomic import write_json
from rlpack.bench.device import bench_device, device_info, synchronize
from rlpack.evaluation import evaluate
from rlpack.models import NetworkPolicy, bf16_is_fast, load_network, observation_keys
from rlpack.models.precision import cpu_bf16_flags
from rlpack.policies import make_policy

ROOT = pathlib.Path(__file__).resolve().parents[2]
WIDTHS = (64, 128)
PRECISIONS = ("float32", "bfloat16")


def cpu_info() -> dict[str, object]:
    """The CPU's model name and which bfloat16 units it reports (``/proc/cpuinfo``)."""
    model = ""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:  # not Linux
        pass
    return {"cpu_model": model or platform.processor(),
            "cpu_bf16_flags": sorted(cpu_bf16_flags())}


def bench_config(width: int, precision: str, **overrides) -> AlphaBPPConfig:
    """The cut1_k0_b1 cell's config with ``width`` x 6 nets, no warm start, no logging."""
    cfg = {**cell_config("cut1_k0_b1"), "net_width": width, "precision": precision,
           "search_dtype": precision, "pretrain_teacher": "", "num_envs": 16,
           "steps_per_iteration": 1, "wandb": "disabled", "progress": False, **overrides}
    cfg["bin_size"] = tuple(cfg["bin_size"])
    return AlphaBPPConfig(**cfg)


def supervised_rate(width: int, precision: str, samples: int, **overrides) -> float:
    """Samples/s of one supervised epoch over ``samples`` first-fit moves."""
    algo = AlphaBPP(bench_config(width, precision, **overrides))
    env = make_env(dataclasses.replace(algo.cfg, device="cpu"), num_envs=64,
                   seed=algo.cfg.seed + 104729)  # the teacher plays on the CPU
    data = teacher_steps(env, make_policy("first-fit", env), episodes=samples // 10,
                         keys=observation_keys(algo.net))[:samples]
    fit_policy(algo.net, data[:256], epochs=1)  # warm-up
    start = time.perf_counter()
    fit_policy(algo.net, data, epochs=1, batch_size=256)
    synchronize(algo.cfg.device)
    return data.shape[0] / (time.perf_counter() - start)


def rl_rate(width: int, precision: str, updates: int, **overrides) -> float:
    """RL-stage updates per minute (play + update)."""
    algo = AlphaBPP(bench_config(width, precision, rl_iterations=updates + 1, **overrides))
    algo.rl_iteration()  # warm-up
    start = time.perf_counter()
    for _ in range(updates):
        algo.rl_iteration()
    synchronize(algo.cfg.device)
    return 60 * updates / (time.perf_counter() - start)


def search_rate(width: int, precision: str, iterations: int, **overrides) -> float:
    """Searched decisions/s of the search stage's collection (16 trees, 24 simulations)."""
    algo = AlphaBPP(bench_config(width, precision, updates_per_iteration=0, **overrides))
    next(algo._batches)  # warm-up
    start, decisions = time.perf_counter(), 0
    for _ in range(iterations):
        decisions += next(algo._batches).batch_size.numel()
    synchronize(algo.cfg.device)
    algo.close()
    return decisions / (time.perf_counter() - start)


def paired_curve(start: pathlib.Path, updates: int, every: int) -> list[dict]:
    """The RL stage from ``start`` in both precisions: held-out utilisation by update."""
    rows = []
    for precision in PRECISIONS:
        algo = AlphaBPP(bench_config(64, precision, init_network=str(start),
                                     rl_iterations=updates))
        policy = NetworkPolicy(load_network(start))  # float32 scoring, whatever the training
        for done in range(updates + 1):
            if done % every == 0:
                policy.net.load_state_dict(algo.net.state_dict())
                result = evaluate(policy, algo.eval_set, bin_size=algo.cfg.bin_size,
                                  buffer_size=1, rotations=0, rules="paper")
                rows.append({"precision": precision, "updates": done,
                             "heldout_utilization": result.summary()["mean"]["utilization"]})
                print(f"  curve {precision:>8} update {done:>4}: "
                      f"{rows[-1]['heldout_utilization']:.4f}", flush=True)
            if done < updates:
                algo.rl_iteration()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples, updates, iterations")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (default 1: on a busy 2-core CPU, the fastest)")
    parser.add_argument("--curve", action="store_true", help="also the paired learning curve")
    parser.add_argument("--curve-start", type=pathlib.Path,
                        default=ROOT / "docs/results/alphabpp_cut1_sl64_network.pt")
    parser.add_argument("--curve-updates", type=int, default=100)
    parser.add_argument("--curve-every", type=int, default=25)
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="default docs/bench/train.json")
    parser.add_argument("--device", default="cpu", help="where the nets train (default cpu)")
    parser.add_argument("--widths", default=",".join(map(str, WIDTHS)),
                        help="comma-separated net widths, each x 6 layers (default %(default)s)")
    parser.add_argument("--simulations", type=int, default=None,
                        help="search simulations (default: the cell's, 24)")
    args = parser.parse_args(argv)
    device = bench_device(parser, args.device)
    if device.type != "cpu" and args.out is None:
        parser.error(f"--device {args.device} needs --out (docs/bench/train.json holds the CPU figures)")
    args.out = args.out or ROOT / "docs/bench/train.json"
    widths = [int(v) for v in args.widths.split(",")]
    overrides = {"device": str(device)}
    if args.simulations:
        overrides["simulations"] = args.simulations
    torch.set_num_threads(args.threads)
    samples, updates, iterations = (1024, 1, 1) if args.quick else (4096, 3, 2)
    rows = []
    print(f"{'net':>6} {'precision':>9} {'supervised/s':>13} {'RL updates/min':>15} "
          f"{'decisions/s':>12}", flush=True)
    for width in widths:
        for precision in PRECISIONS:
            row = {"net": f"{width}x6", "precision": precision,
                   "supervised_samples_per_s": supervised_rate(width, precision, samples, **overrides),
                   "rl_updates_per_min": rl_rate(width, precision, updates, **overrides),
                   "search_decisions_per_s": search_rate(width, precision, iterations, **overrides)}
            rows.append(row)
            print(f"{row['net']:>6} {precision:>9} {row['supervised_samples_per_s']:>13,.0f} "
                  f"{row['rl_updates_per_min']:>15.1f} {row['search_decisions_per_s']:>12.2f}",
                  flush=True)
    speedups = {}
    for width in widths:
        fp32, fast = (next(r for r in rows if r["net"] == f"{width}x6" and r["precision"] == p)
                      for p in PRECISIONS)
        speedups[f"{width}x6"] = {k: fast[k] / fp32[k] for k in fp32 if k.endswith(("_s", "_min"))}
        print(f"{width}x6 speed-up: " + ", ".join(f"{k} {v:.2f}x"
                                                 for k, v in speedups[f'{width}x6'].items()))
    extra = {} if device.type == "cpu" else device_info(device)  # (the CPU file as it was)
    out = {**extra, "benchmark": "AlphaBPP training stages, cut1 cell (k=0, b=1, 10x10x10): float32 "
                        "against bfloat16 autocast + channels-last",
           "command": "python -m rlpack.bench.train" + (" --quick" if args.quick else "")
                      + (" --curve" if args.curve else ""),
           "bf16_is_fast_here": bf16_is_fast(device), "torch_threads": torch.get_num_threads(),
           "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
           "machine": platform.machine(), **cpu_info(), "python": platform.python_version(),
           "torch": torch.__version__, "results": rows, "speedup": speedups}
    if args.curve:
        out["curve"] = {"start": str(args.curve_start.relative_to(ROOT)
                                     if args.curve_start.is_relative_to(ROOT) else args.curve_start),
                        "held_out": "200 generated cut1 sequences (eval_seed), greedy, float32",
                        "rows": paired_curve(args.curve_start, args.curve_updates,
                                             args.curve_every)}
    write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
