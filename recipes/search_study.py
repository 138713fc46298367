"""How good are the AlphaBPP search's targets? The network alone against its own searches.

For one trained network, on held-out generated sequences (never a test set), this
measures the greedy network alone and the MCTS built on it (the network as prior and
rollout policy, as in training) in several settings: oracle or not, rollout
temperature, the model of unseen items. A search that scores below the network alone
cannot teach it; an oracle search far above it teaches moves that depend on items the
network never sees. Prints one line per setting and writes a JSON file::

    python recipes/search_study.py --checkpoint docs/results/alphabpp_cut1_warm_network.pt \\
        --out docs/studies/search_cut1_warm.json

Every setting is evaluated with ``rlpack.evaluation.evaluate`` (placements replayed on
fresh height maps); the ``oracle`` settings are labelled as such.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from rlpack.algorithms.alphabpp import AlphaBPPConfig, make_item_model
from rlpack.algorithms.common import make_env, make_eval_set
from rlpack.evaluation import evaluate, set_threads, versions, write_json
from rlpack.models.precision import resolve_precision

# name -> MCTS settings (besides the network as prior and "prior" rollouts)
SETTINGS = {
    "oracle, rollouts sampled (T=1, the paper)": dict(oracle=True, rollout_temperature=1.0),
    "oracle, greedy rollouts (T=0)": dict(oracle=True, rollout_temperature=0.0),
    "non-oracle uniform items, T=1": dict(rollout_temperature=1.0),
    "non-oracle uniform items, T=0": dict(rollout_temperature=0.0),
    "non-oracle training item frequencies, T=0": dict(rollout_temperature=0.0, item_model="training"),
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a network.pt (recipes/train.py --algo alphabpp)")
    p.add_argument("--data", default="cut1", help="generator of the held-out sequences (default: cut1)")
    p.add_argument("--num", type=int, default=48, help="held-out sequences (default: 48)")
    p.add_argument("--simulations", type=int, default=24, help="per decision (default: 24, the CPU config)")
    p.add_argument("--out", default=None, help="JSON file to write (default: print only)")
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    set_threads(args.threads)
    cfg = AlphaBPPConfig(data=args.data, eval_data=args.data, eval_num=args.num)
    data = make_eval_set(cfg)  # the training recipe's held-out set: seed eval_seed, never training
    env_kw = dict(bin_size=cfg.bin_size, buffer_size=1, rotations=0, rules=cfg.rules)
    training = AlphaBPPConfig(data=args.data, eval_data=args.data, oracle=False, item_model="training")
    training_items = make_item_model(make_env(training, num_envs=1), training)  # as training builds it
    rows = []

    def run(name: str, policy: str, kwargs: dict, oracle: bool) -> None:
        t0 = time.perf_counter()
        result = evaluate(policy, data, policy_kwargs=kwargs, **env_kw)
        util = result.summary()["mean"]["utilization"]
        rows.append({"setting": name, "oracle": oracle, "utilization": util,
                     "stderr_utilization": result.summary()["stderr"]["utilization"],
                     "wall_time_s": time.perf_counter() - t0})
        print(f"{name:45s} {100 * util:5.1f}%  ({rows[-1]['wall_time_s']:.0f} s)", flush=True)

    run("network alone (greedy)", "network", {"checkpoint": args.checkpoint}, False)
    for name, setting in SETTINGS.items():
        setting = dict(setting)
        if setting.pop("item_model", None) == "training":
            setting["item_model"] = training_items
        kwargs = {"checkpoint": args.checkpoint, "simulations": args.simulations,
                  "rollout_policy": "prior", "network_dtype": resolve_precision("auto"), **setting}
        run(name, "mcts", kwargs, bool(setting.get("oracle")))
    doc = {"checkpoint": args.checkpoint, "held_out": f"{args.num} generated {args.data} sequences "
           f"(seed {cfg.eval_seed})", "simulations": args.simulations, "rows": rows,
           "command": "python recipes/search_study.py " + shlex.join(sys.argv[1:] if argv is None else argv),
           "versions": versions()}
    if args.out:
        write_json(args.out, doc)
        print(f"wrote {args.out}")
    return doc


if __name__ == "__main__":
    main()
