"""Benchmark: ``best``'s ranking, compiled (one numba pass a row) against batched ops.

Run ``python -m rlpack.bench.ranking`` (``--quick`` for a short run). Two parts:

* :meth:`BestScore.preference` (what a network reading ``best``'s ranking computes in
  every forward pass) on states of CUT-2 episodes played by ``best`` (the first
  ``STEPS`` decisions, every one timed), for the cells' (b, k) in {(1, 0), (1, 1), (3, 0)}
  and N in {1, 16, 100} rows a call: ms a call with ``fused=True``
  (:mod:`rlpack.heuristics.best_kernel`) and ``fused=False`` (torch ops around the
  numba feature kernels, the path before it), and whether the two agree exactly;
* one search decision with a committed network that reads the ranking
  (``docs/results/networks/cut1_k0_b1.pt``: 4 x ``best``'s ranking on its logits) as
  prior and greedy rollouts, 16 fresh CUT-1 roots, non-oracle, ``--simulations`` each,
  both ways.

Figures go to stdout and to ``docs/bench/ranking.json`` (written atomically), with the
torch thread count and the load average (figures taken under load are lower).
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
from rlpack.cli import optional_path
from rlpack.envs import PackingEnv
from rlpack.heuristics.best import BestScore

CONFIGS = ((1, 0), (1, 1), (3, 0))
BATCHES = (1, 16, 100)
STEPS = 12
NETWORK = pathlib.Path("docs/results/networks/cut1_k0_b1.pt")
OUT = pathlib.Path("docs/bench/ranking.json")


def episode_states(buffer_size: int, rotations: int, batch: int, steps: int) -> tuple[PackingEnv, list]:
    """The first ``steps`` observations of CUT-2 episodes played by ``best``."""
    env = PackingEnv(batch_size=batch, buffer_size=buffer_size, rotations=rotations,
                     generator="cut2", seed=3)
    policy, td, states = BestScore.from_env(env), env.reset(), []
    for _ in range(steps):
        states.append(td.clone())
        td = step_mdp(env.step(policy(td)))
    return env, states


def measure_ranking(buffer_size: int, rotations: int, batch: int, steps: int = STEPS) -> dict:
    """ms per :meth:`BestScore.preference` call, fused and not, over an episode's states."""
    env, states = episode_states(buffer_size, rotations, batch, steps)
    row = {"part": "ranking", "b": buffer_size, "k": rotations, "N": batch, "states": len(states)}
    outputs = {}
    for fused in (True, False):
        scorer = BestScore.from_env(env, fused=fused)
        scorer.preference(states[0])  # compile / warm up
        start = time.perf_counter()
        outputs[fused] = [scorer.preference(td) for td in states]
        row[f"ms_{'fused' if fused else 'ops'}"] = 1e3 * (time.perf_counter() - start) / len(states)
    row["speedup"] = row["ms_ops"] / row["ms_fused"]
    row["equal"] = all(torch.equal(a, b) for a, b in zip(outputs[True], outputs[False]))
    return row


def measure_search(simulations: int, batch: int = 16) -> dict:
    """Seconds for one search decision with the committed blend network, fused and not."""
    from rlpack.models import load_network, make_policy_value
    from rlpack.models.precision import resolve_precision
    from rlpack.planners import MCTS

    dtype = resolve_precision("auto")
    env = PackingEnv(batch_size=batch, generator="cut1", seed=5)
    net = load_network(NETWORK).eval().set_precision(dtype)
    row = {"part": "search", "network": str(NETWORK), "N": batch, "simulations": simulations,
           "dtype": str(dtype).replace("torch.", "")}
    td = env.reset()
    for fused in (True, False):
        net.scorer.fused = fused
        prior, _ = make_policy_value(net)
        planner = MCTS(env, simulations=simulations, rollout_policy="prior", prior_net=prior,
                       rollout_temperature=0.0, network_dtype=dtype, oracle=False, seed=0)
        MCTS(env, simulations=2, rollout_policy="prior", prior_net=prior, rollout_temperature=0.0,
             network_dtype=dtype, seed=0)(td.clone())  # warm up
        start = time.perf_counter()
        planner(td.clone())
        row[f"s_{'fused' if fused else 'ops'}"] = time.perf_counter() - start
    row["speedup"] = row["s_ops"] / row["s_fused"]
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N in {1, 16}, 4 states, 8 simulations")
    parser.add_argument("--simulations", type=int, default=32, help="search part (default 32)")
    parser.add_argument("--skip-search", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--out", type=optional_path, default=OUT, help="results file ('' = none)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    batches, steps = ((1, 16), 4) if args.quick else (BATCHES, STEPS)
    rows = []
    for b, k in CONFIGS:
        for n in batches:
            row = measure_ranking(b, k, n, steps)
            rows.append(row)
            print(f"ranking b={b} k={k} N={n:>3}: fused {row['ms_fused']:7.2f} ms, ops "
                  f"{row['ms_ops']:7.2f} ms a call (x{row['speedup']:.1f}; equal: {row['equal']})",
                  flush=True)
    if not args.skip_search:
        row = measure_search(8 if args.quick else args.simulations)
        rows.append(row)
        print(f"search N={row['N']}, {row['simulations']} simulations: fused {row['s_fused']:.2f} s, "
              f"ops {row['s_ops']:.2f} s a decision (x{row['speedup']:.2f})", flush=True)
    if args.out is not None:
        write_json(args.out, {"benchmark": "rlpack.bench.ranking", "rows": rows,
                              "threads": torch.get_num_threads(), "load_average": os.getloadavg(),
                              "machine": platform.processor() or platform.machine(),
                              "torch": torch.__version__, "quick": args.quick})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
