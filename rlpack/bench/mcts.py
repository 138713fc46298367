"""Benchmark: MCTS simulations per second, 100 simulations a decision, N in {1, 16, 64} trees.

Run ``python -m rlpack.bench.mcts`` (``--quick`` for a short run). Two parts:

* heuristic rollouts (first-fit rollouts and prior, the compiled search), non-oracle,
  for (b, k) in {(1, 0), (3, 1)}: RS episodes are played with the planner for
  ``--seconds`` per setting; simulations/s = simulations of live rows / search time,
  averaged over whole episodes (early decisions have the longest rollouts);
* the paper-size network (6 conv layers, 128 planes: ``rlpack.models`` preset
  ``"paper"``, untrained) as prior and rollout policy (actions sampled), b=1, k=0,
  bfloat16 autocast, non-oracle (each simulation also plays the baseline on its own
  drawn items) and oracle (the paper's training setting): the first decision of
  fresh RS episodes (the longest rollouts, so the slowest decision of an episode;
  an untrained network's rollouts end sooner than a trained one's).

Figures go to stdout and to ``docs/bench/mcts.json`` (written atomically), with the
torch thread count and the machine's load average (this machine is shared: figures
taken under load are lower).

``--device cuda`` runs the network part there (env, search and network on the GPU); the
heuristic part is the compiled CPU search, so it is skipped. It needs ``--out`` (the
committed ``mcts.json`` holds the CPU figures; ``scripts/gpu_check.sh`` writes both sides
to ``docs/bench/gpu.json``).

Reference points (issue 5): the seed paper's 100 simulations in 0.80 s per tree with
a GPU (125/s); targets here: >= 10,000 simulations/s with heuristic rollouts and
>= 125/s with the paper-size network.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import tempfile
import time

import torch

from rlpack.bench.device import bench_device, device_info, synchronize
from rlpack.envs import PackingEnv
from rlpack.planners import MCTS

BATCHES = (1, 16, 64)
HEURISTIC_CONFIGS = ((1, 0), (3, 1))
SIMULATIONS = 100


def write_json(path: pathlib.Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (temp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    os.replace(tmp, path)


def measure_heuristic(batch: int, buffer_size: int, rotations: int, seconds: float,
                      simulations: int = SIMULATIONS) -> dict:
    """Play RS episodes with the compiled first-fit MCTS for about ``seconds`` of search."""
    env = PackingEnv(batch_size=batch, buffer_size=buffer_size, rotations=rotations,
                     generator="rs", seed=0)
    planner = MCTS(env, simulations=simulations, rollout_policy="first-fit", seed=0)
    td = env.reset()
    planner(td.clone())  # compile / warm up
    sims = decisions = 0
    busy = 0.0
    while busy < seconds or decisions == 0:
        if bool(td["done"].all()):
            td = env.reset()
        live = int((~td["done"]).sum())
        start = time.perf_counter()
        td = planner(td)
        busy += time.perf_counter() - start
        sims += live * simulations
        decisions += 1
        td = env.step(td)["next"]
    return {"part": "heuristic", "N": batch, "b": buffer_size, "k": rotations,
            "rollout": "first-fit", "backend": planner.backend, "oracle": False,
            "simulations": simulations, "decisions": decisions,
            "simulations_per_s": sims / busy, "s_per_decision": busy / decisions}


def measure_network(batch: int, decisions: int, simulations: int = SIMULATIONS,
                    dtype: torch.dtype | None = torch.bfloat16, oracle: bool = False,
                    device: str = "cpu") -> dict:
    """First decision(s) of fresh RS episodes with the paper-size network as prior and rollout."""
    from rlpack.models import from_env, make_policy_value

    env = PackingEnv(batch_size=batch, generator="rs", seed=0, device=device)
    net = from_env(env, "paper").eval().set_precision(dtype)  # + channels-last with bf16
    prior, _ = make_policy_value(net)
    planner = MCTS(env, simulations=simulations, rollout_policy="prior", prior_net=prior,
                   network_dtype=dtype, oracle=oracle, seed=0)
    MCTS(env, simulations=2, rollout_policy="prior", prior_net=prior, network_dtype=dtype,
         seed=0)(env.reset())  # warm up
    busy = 0.0
    for _ in range(decisions):
        td = env.reset()
        start = time.perf_counter()
        planner(td)
        synchronize(device)
        busy += time.perf_counter() - start
    return {"part": "network", "N": batch, "b": 1, "k": 0, "network": "paper (6 conv, 128 planes)",
            "rollout": "prior (sampled)", "dtype": str(dtype).replace("torch.", ""),
            "backend": planner.backend, "oracle": oracle, "simulations": simulations,
            "decisions": decisions, "simulations_per_s": batch * simulations * decisions / busy,
            "s_per_decision": busy / decisions}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0,
                        help="timed search seconds per heuristic setting")
    parser.add_argument("--network-decisions", type=int, default=1,
                        help="first decisions timed per network setting")
    parser.add_argument("--quick", action="store_true",
                        help="0.5 s per heuristic setting, 20 simulations for the network")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (default 1: on a busy 2-core CPU, the fastest)")
    parser.add_argument("--fp32", action="store_true", help="no bfloat16 autocast for the network")
    parser.add_argument("--skip-network", action="store_true")
    parser.add_argument("--skip-heuristic", action="store_true")
    parser.add_argument("--simulations", type=int, default=None,
                        help="simulations per network decision (default 100; 20 with --quick)")
    parser.add_argument("--batches", default=",".join(map(str, BATCHES)),
                        help="comma-separated numbers of trees N (default %(default)s)")
    parser.add_argument("--device", default="cpu",
                        help="where the network part runs (default cpu; not cpu: no heuristic part)")
    parser.add_argument("--out", default=None, help="default docs/bench/mcts.json")
    args = parser.parse_args(argv)
    device = bench_device(parser, args.device)
    if device.type != "cpu" and args.out is None:
        parser.error(f"--device {args.device} needs --out (docs/bench/mcts.json holds the CPU figures)")
    batches = [int(v) for v in args.batches.split(",")]
    out_path = pathlib.Path(args.out or pathlib.Path(__file__).resolve().parents[2]
                            / "docs/bench/mcts.json")
    torch.set_num_threads(args.threads)
    seconds = 0.5 if args.quick else args.seconds
    rows = []
    print(f"{'part':>9} {'oracle':>6} {'N':>3} {'b':>2} {'k':>2} {'sims/s':>10} {'s/decision':>11}")

    def show(row: dict) -> None:
        rows.append(row)
        print(f"{row['part']:>9} {str(row['oracle']):>6} {row['N']:>3} {row['b']:>2} {row['k']:>2} "
              f"{row['simulations_per_s']:>10,.0f} {row['s_per_decision']:>11.3f}", flush=True)

    if device.type == "cpu" and not args.skip_heuristic:
        for b, k in HEURISTIC_CONFIGS:
            for n in batches:
                show(measure_heuristic(n, b, k, seconds))
    if not args.skip_network:
        sims = args.simulations or (20 if args.quick else SIMULATIONS)
        for oracle in (False, True):
            for n in batches:
                show(measure_network(n, args.network_decisions, sims,
                                     None if args.fp32 else torch.bfloat16, oracle, str(device)))
    extra = {} if device.type == "cpu" else device_info(device)  # (the CPU file as it was)
    write_json(out_path, {**extra,
        "benchmark": ("MCTS simulations/s: RS episodes, 10x10x10, rules 'paper', 100 simulations "
                      "a decision; non-oracle unless a row says oracle"),
        "command": "python -m rlpack.bench.mcts" + (" --quick" if args.quick else ""),
        "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()), "machine": platform.machine(),
        "processor": platform.processor(), "python": platform.python_version(),
        "torch": torch.__version__, "results": rows,
    })
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
