"""Benchmark: training-data collection with the local, multi and Ray collectors, in one run.

Run ``python -m rlpack.bench.collect``. For two collections, each with
``collector`` local (1 process), multi (``MultiSyncCollector``) and ray
(:class:`~rlpack.distributed.RayCollection` on a local Ray runtime) at 1 and 2 workers,
and ray with ``prefetch`` (the workers collect the next batch while the learner updates):

* ``alphabpp``: the search collection (:class:`~rlpack.algorithms.search_policy.SearchPolicy`,
  oracle MCTS with network rollouts), cut1, 10x10x10, b=1, 64x4 nets, no updates;
* ``acktr``: the actor-critic collection of ACKTR's defaults (sampled network actions),
  with its K-FAC update between batches and the weight sync after it.

Each run's first iteration (worker start-up, first weight sync) is not timed. Two
figures per setting over the next ``--search-iterations`` / ``--acktr-iterations``
iterations: ``frames_per_s`` of the collection alone (the algorithms' ``time/collect_s``:
the learner waiting for a batch, from request, or from the prefetched request, to merged
TensorDict), and ``iteration_frames_per_s`` of whole iterations (collection, update,
weight sync: what a training run gets). Also written: the bytes that move per iteration
(the policy weights to each worker, the frames back), Ray's overhead against local at 1
worker and the 2-worker speed-ups, the core count and the load average (the machine may
be running other jobs: say so with ``--note``).

Figures go to stdout and ``docs/bench/collect.json`` (atomically).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

import torch
from tensordict import TensorDict

from rlpack.algorithms import ALGORITHMS, make_algorithm
from rlpack.atomic import write_json

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: (collector, workers, prefetch): row "ray+prefetch/2" is 2 Ray workers with ``prefetch``
RUNS = (("local", 1, False), ("multi", 1, False), ("multi", 2, False), ("ray", 1, False),
        ("ray", 2, False), ("ray", 1, True), ("ray", 2, True))


def run_key(collector: str, workers: int, prefetch: bool) -> str:
    return f"{collector}{'+prefetch' if prefetch else ''}/{workers}"


def bench_config(algo: str, collector: str, workers: int, simulations: int = 16,
                 prefetch: bool = False):
    """The benchmarked config of ``algo`` (no evaluation, no logs)."""
    common = dict(data="cut1", eval_data="cut1", collector=collector, workers=workers,
                  prefetch=prefetch, eval_every=0, wandb="disabled", progress=False, threads=1)
    if algo == "alphabpp":  # collection only: no updates, so no weight sync between batches
        return ALGORITHMS[algo].config(**common, num_envs=4, steps_per_iteration=2,
                                       simulations=simulations, updates_per_iteration=0,
                                       precision="float32")
    return ALGORITHMS[algo].config(**common)


def wire_bytes(algo, batch_bytes: int) -> dict[str, int]:
    """What moves per iteration: the policy weights (to each worker) and one batch (back)."""
    return {"weights_to_each_worker": int(TensorDict.from_module(algo.net).bytes()),
            "frames_back_per_iteration": int(batch_bytes)}


def bench_one(algo_name: str, collector: str, workers: int, iterations: int,
              simulations: int, prefetch: bool = False) -> dict[str, float]:
    """Frames/s of ``iterations`` timed collections (after one untimed) of one setting:
    of the collection alone (the learner waiting for its batch) and of whole iterations."""
    cfg = bench_config(algo_name, collector, workers, simulations, prefetch)
    algo = make_algorithm(algo_name, cfg)
    inner, sizes = algo._batches, []

    def batches():
        for batch in inner:
            sizes.append(batch.bytes())
            yield batch

    algo._batches = batches()
    try:
        algo.iteration(0)
        seconds, frames = 0.0, 0
        start = time.perf_counter()
        for index in range(1, iterations + 1):
            before = algo.frames
            seconds += algo.iteration(index)["time/collect_s"]
            frames += algo.frames - before
        wall = time.perf_counter() - start
        out = {"frames": frames, "collect_s": seconds, "frames_per_s": frames / seconds,
               "iteration_s": wall, "iteration_frames_per_s": frames / wall}
        out.update(wire_bytes(algo, sizes[-1]))
        return out
    finally:
        algo.close()


def summarize(rows: dict[str, dict[str, float]]) -> dict[str, float]:
    """Ray's overhead against local at 1 worker, and the 2-worker speed-ups: of the
    collection (frames/s while the learner waits) and of whole iterations (``iteration_``:
    collection, update and weight sync, what a training run gets)."""
    fps = {k: v["frames_per_s"] for k, v in rows.items()}
    it = {k: v["iteration_frames_per_s"] for k, v in rows.items()}
    return {"ray_overhead_vs_local_1_worker": 1.0 - fps["ray/1"] / fps["local/1"],
            "multi_overhead_vs_local_1_worker": 1.0 - fps["multi/1"] / fps["local/1"],
            "ray_speedup_2_vs_1_workers": fps["ray/2"] / fps["ray/1"],
            "multi_speedup_2_vs_1_workers": fps["multi/2"] / fps["multi/1"],
            "ray_2_workers_vs_local": fps["ray/2"] / fps["local/1"],
            "iteration_ray_overhead_vs_local_1_worker": 1.0 - it["ray/1"] / it["local/1"],
            "iteration_ray_prefetch_overhead_vs_local_1_worker":
                1.0 - it["ray+prefetch/1"] / it["local/1"],
            "iteration_ray_prefetch_speedup_2_vs_1_workers": it["ray+prefetch/2"] / it["ray+prefetch/1"],
            "iteration_ray_prefetch_2_workers_vs_local": it["ray+prefetch/2"] / it["local/1"]}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--search-iterations", type=int, default=4,
                   help="alphabpp: timed collections per setting")
    p.add_argument("--acktr-iterations", type=int, default=20, help="acktr: timed collections per setting")
    p.add_argument("--simulations", type=int, default=16, help="alphabpp: simulations a decision")
    p.add_argument("--algos", nargs="+", default=["alphabpp", "acktr"], choices=["alphabpp", "acktr"])
    p.add_argument("--note", default="", help="what else ran on the machine")
    p.add_argument("--out", type=pathlib.Path, default=ROOT / "docs" / "bench" / "collect.json")
    args = p.parse_args(argv)
    from rlpack.distributed import ray_runtime

    torch.set_num_threads(1)
    load_before = os.getloadavg()
    result: dict = {"cores": os.cpu_count(), "platform": platform.platform(),
                    "torch": torch.__version__, "load_average_before": load_before,
                    "note": args.note, "simulations": args.simulations, "algorithms": {}}
    with ray_runtime("", 2) as ray:
        result["ray"] = ray.__version__
        for name in args.algos:
            rows = {}
            iterations = args.search_iterations if name == "alphabpp" else args.acktr_iterations
            for collector, workers, prefetch in RUNS:
                start = time.perf_counter()
                key = run_key(collector, workers, prefetch)
                rows[key] = row = bench_one(name, collector, workers, iterations, args.simulations,
                                            prefetch)
                print(f"{name:8s} {key:16s}: collection {row['frames_per_s']:8.1f} frames/s, "
                      f"iterations {row['iteration_frames_per_s']:8.1f} frames/s ({row['frames']} "
                      f"frames; setting took {time.perf_counter() - start:.0f} s)", flush=True)
            result["algorithms"][name] = {"config": _plain(bench_config(name, "local", 1, args.simulations)),
                                          "timed_iterations": iterations, "runs": rows,
                                          "summary": summarize(rows)}
            print(name, {k: round(v, 3) for k, v in result["algorithms"][name]["summary"].items()})
    result["load_average_after"] = os.getloadavg()
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return result


def _plain(cfg) -> dict:
    """The config fields that set the collection's size."""
    keys = ("data", "bin_size", "buffer_size", "rotations", "num_envs", "net_width", "net_depth",
            "simulations", "steps_per_iteration", "rollout_steps", "oracle")
    return {k: getattr(cfg, k) for k in keys if hasattr(cfg, k)}


if __name__ == "__main__":
    main()
