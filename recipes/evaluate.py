"""Evaluate a packing policy on item sequences: print the paper-style table, write results and plans.

With no arguments it runs a quick demo: the best heuristic with a buffer of 3 on 32
generated CUT-2 sequences, printing the table and writing one PNG::

    python recipes/evaluate.py

The seed paper's protocol (Zhao et al.'s test files, sequences 1..100, rules "paper",
10x10x10), e.g. one cell of its Table II::

    python recipes/evaluate.py --policy first-fit --data zhao:cut1 --first 1 --num 100 \\
        --buffer-size 1 --rotations 0 --rules paper --out outputs/ff-cut1

Writes ``OUT/results.json`` (config, per-sequence numbers, means, standard errors,
wall time, versions), ``OUT/placements.jsonl`` (one episode a line, schema in
:mod:`rlpack.evaluation`) and, with ``--render N``, ``OUT/<dataset>_<index>.png`` for
the first N episodes. Every written placement is replayed on a fresh height map and
checked against the printed numbers (skip with ``--no-check``).

``--data`` takes one or more of: a generator name (``rs``, ``cut1``, ``cut2``; then
``--first/--num/--seed`` pick the generated sequences), ``zhao:cut1|cut2|rs`` (Zhao et
al.'s test files), or a path to a Zhao ``.pt`` / JSON sequence file.

``--against POLICY`` also runs a second policy (default settings) on the same sequences
and prints the paired difference (mean, standard error, wins / ties / losses per
sequence; ``rlpack.evaluation.paired_difference``), the fair way to say whether one
policy beats another on 100 sequences. ``--against network`` takes
``--against-checkpoint PATH``, else the main ``--checkpoint``::

    python recipes/evaluate.py --policy network --checkpoint run/network.pt \
        --data zhao:cut1 --first 1 --num 100 --buffer-size 1 --against best

``--workers N`` splits each data set's sequences across N Ray workers (a local Ray
runtime, or the cluster at ``--ray-address``; ``pip install '.[ray]'``): the same numbers
and plans as one process for a deterministic policy (``docs/distributed.md``).

Every option is checked before any work (policies are built once on a one-row env, so a
missing or unfit checkpoint, a bad ``--device`` or an ``--out`` that is a file fails in
seconds), and ``results.json`` / ``placements.jsonl`` of the main policy are written
before ``--against`` runs; ``results.json`` is then rewritten with the comparison.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import sys
import time

from rlpack.cli import check_device, check_output_dir
from rlpack.envs import PackingEnv
from rlpack.evaluation import (
    paired_difference,
    set_threads,
    load_dataset,
    read_jsonl,
    replay_episode,
    versions,
    write_json,
    write_jsonl,
)
from rlpack.policies import BEST_HEURISTIC, POLICIES, make_policy


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=BEST_HEURISTIC,
                   help=f"policy name, one of {sorted(POLICIES)} (default: %(default)s)")
    p.add_argument("--checkpoint", default=None, help="checkpoint path, for trained policies")
    p.add_argument("--policy-kwargs", default="{}", type=json.loads,
                   help="JSON object of extra policy arguments, e.g. '{\"seed\": 1}'")
    p.add_argument("--data", nargs="+", default=["cut2"],
                   help="generator name(s), zhao:NAME, or sequence file path(s) (default: cut2)")
    p.add_argument("--first", type=int, default=1, help="index of the first sequence (default: 1)")
    p.add_argument("--num", type=int, default=32, help="number of sequences (default: 32)")
    p.add_argument("--seed", type=int, default=0, help="generator seed (default: 0)")
    p.add_argument("--buffer-size", type=int, default=3, help="b, items to choose from (default: 3)")
    p.add_argument("--rotations", type=int, default=0, choices=(0, 1, 5), help="k (default: 0)")
    p.add_argument("--lookahead", type=int, default=0, help="visible future items (default: 0)")
    p.add_argument("--rules", default="paper", help="support rule set (default: paper)")
    p.add_argument("--bin", type=int, nargs=3, default=(10, 10, 10), metavar=("W", "L", "H"))
    p.add_argument("--backend", default="auto", choices=("auto", "numba", "torch"))
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="outputs/evaluate", help="output folder (default: %(default)s)")
    p.add_argument("--render", type=int, default=1, metavar="N",
                   help="write a PNG of the first N episodes (default: 1)")
    p.add_argument("--no-check", action="store_true", help="skip the replay check of the plans")
    p.add_argument("--against", default=None, choices=sorted(POLICIES), metavar="POLICY",
                   help="also run this policy (default settings) on the same sequences and print "
                        "the paired difference")
    p.add_argument("--against-checkpoint", default=None, metavar="PATH",
                   help="checkpoint of the --against policy (default: --checkpoint when --against "
                        "is 'network')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    mcts = p.add_argument_group("planner (--policy mcts)")
    mcts.add_argument("--simulations", type=int, default=None, help="simulations per decision (100)")
    mcts.add_argument("--rollout-policy", default=None,
                      help="heuristic for rollouts (first-fit), or 'prior' to sample the network")
    mcts.add_argument("--oracle", action="store_true",
                      help="let the search see the true future items (labelled oracle in results)")
    mcts.add_argument("--item-data", default=None,
                      help="training sequence file for the hidden-item model (default: uniform)")
    mcts.add_argument("--item-tails", action="store_true",
                      help="continue the --item-data sequences from the volume seen, instead of "
                           "drawing items i.i.d. by their frequencies")
    mcts.add_argument("--value-checkpoint", default=None, metavar="PATH",
                      help="score new leaves by this value file's estimate of the final "
                           "utilisation (recipes/fit_value.py; leaf_eval='utilization'), no rollouts")
    mcts.add_argument("--leaf-mix", type=float, default=None, metavar="LAMBDA",
                      help="with --value-checkpoint: score a leaf (1 - LAMBDA) x the value's "
                           "estimate + LAMBDA x a rollout's (AlphaGo's mixed leaves; 0.5 theirs)")
    look = p.add_argument_group("looking at packings")
    look.add_argument("--physics", action="store_true",
                      help="MuJoCo check of every packing (needs the physics extra)")
    look.add_argument("--gif", type=int, default=0, metavar="N", help="animated GIF of the first N episodes")
    look.add_argument("--html", type=int, default=0, metavar="N",
                      help="interactive 3D page of the first N episodes")
    dist = p.add_argument_group("distributed (Ray; pip install '.[ray]', docs/distributed.md)")
    dist.add_argument("--workers", type=int, default=1,
                      help="split each data set's sequences across N Ray workers (default: 1, "
                           "in this process)")
    dist.add_argument("--ray-address", default="",
                      help="Ray cluster to join (auto, HOST:PORT, ray://HOST:PORT); default: a "
                           "local Ray runtime when --workers > 1")
    p.add_argument("--threads", type=int, default=1,
                   help="torch and numba threads (default: 1; the batched tensors are small, and "
                        "more threads mostly contend)")
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    if not isinstance(args.policy_kwargs, dict):
        p.error("--policy-kwargs must be a JSON object")
    if args.checkpoint is not None:
        args.policy_kwargs["checkpoint"] = args.checkpoint
    if args.leaf_mix is not None and args.value_checkpoint is None:
        p.error("--leaf-mix mixes a rollout with the value of --value-checkpoint FILE: name the file")
    if args.item_tails and args.item_data is None:
        p.error("--item-tails continues the training sequences of --item-data FILE: name the file")
    planner = {"simulations": args.simulations, "rollout_policy": args.rollout_policy,
               "item_data": args.item_data, "oracle": True if args.oracle else None,
               "item_tails": True if args.item_tails else None,
               "value_checkpoint": args.value_checkpoint,
               "leaf_mix": args.leaf_mix,
               "leaf_eval": None if args.value_checkpoint is None else
               "utilization" if args.leaf_mix is None else "mixed"}
    planner = {k: v for k, v in planner.items() if v is not None}
    if planner and args.policy != "mcts":
        flags = ('--' + k.replace('_', '-') for k in planner if k != "leaf_eval")
        p.error(f"{', '.join(flags)} only apply to --policy mcts")
    args.policy_kwargs.update(planner)
    if args.against_checkpoint is not None and args.against is None:
        p.error("--against-checkpoint needs --against POLICY")
    args.against_kwargs = {}
    if args.against == "network" and args.against_checkpoint is None and args.checkpoint is None:
        p.error("--against network needs a checkpoint: --against-checkpoint PATH (or --checkpoint)")
    if args.against is not None:
        against_checkpoint = args.against_checkpoint
        if against_checkpoint is None and args.against == "network":
            against_checkpoint = args.checkpoint
        if against_checkpoint is not None:
            args.against_kwargs["checkpoint"] = against_checkpoint
    return args


def validate(args: argparse.Namespace) -> None:
    """Check every option before any work: device, output folder, and both policies built
    once on a one-row env of the settings (names, arguments, checkpoints and their fit).

    Raises:
        ValueError, FileNotFoundError, FileExistsError: naming the option that is wrong.
    """
    from rlpack.models.checkpoint import check_network_fits, load_network

    check_device(args.device)
    check_output_dir(args.out)
    probe = PackingEnv(batch_size=1, bin_size=args.bin, buffer_size=args.buffer_size,
                       rotations=args.rotations, lookahead=args.lookahead, rules=args.rules,
                       sequences=[[[1, 1, 1]]], backend=args.backend, device=args.device)
    checks = [("--policy", args.policy, args.policy_kwargs, "--checkpoint")]
    if args.against is not None:
        checks.append(("--against", args.against, args.against_kwargs, "--against-checkpoint"))
    for flag, name, kwargs, checkpoint_flag in checks:
        if kwargs.get("checkpoint") is not None:
            path = kwargs["checkpoint"]
            try:
                check_network_fits(load_network(path).shape, probe, path)
            except (ValueError, FileNotFoundError) as err:
                raise type(err)(f"{checkpoint_flag}: {err}") from None
        try:
            make_policy(name, probe, **kwargs)
        except (ValueError, FileNotFoundError) as err:
            raise type(err)(f"{flag} {name}: {err}") from None


def format_table(policy: str, rotations: int, buffer_size: int, cells: list[dict]) -> str:
    """The paper's layout: one row per policy setting, one column per data set."""
    header = ["policy", "k", "b"] + [c["dataset"] for c in cells]
    row = [policy, str(rotations), str(buffer_size)] + [
        f"{c['mean']['packed_items']:.1f} / {100 * c['mean']['utilization']:.1f}%"
        f" (±{100 * c['stderr']['utilization']:.1f})" for c in cells]
    times = ["time", "", ""] + [f"{c['wall_time_s']:.1f} s, {c['episodes']} episodes" for c in cells]
    widths = [max(len(r[i]) for r in (header, row, times)) for i in range(len(header))]
    line = lambda r: "  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths]), line(row), line(times)])


def check_plans(path: pathlib.Path, rules: str) -> int:
    """Replay every line of ``placements.jsonl``; raise if a count or utilisation differs."""
    records = read_jsonl(path)
    for rec in records:
        got = replay_episode(rec, rules)
        if got["packed_items"] != rec["packed_items"] or abs(got["utilization"] - rec["utilization"]) > 1e-12:
            raise RuntimeError(
                f"{path}: replay of {rec['dataset']} sequence {rec['sequence_index']} gives "
                f"{got['packed_items']} items / {got['utilization']:.4f}, the record says "
                f"{rec['packed_items']} / {rec['utilization']:.4f}")
    return len(records)


def run_policy(args: argparse.Namespace, policy: str, data, policy_kwargs: dict, **kwargs):
    """:func:`rlpack.evaluation.evaluate` here, or split across Ray workers with
    ``--workers`` > 1 or ``--ray-address`` (:func:`rlpack.distributed.evaluate_split` decides)."""
    from rlpack.distributed import evaluate_split

    return evaluate_split(policy, data, args.workers, address=args.ray_address,
                          policy_kwargs=policy_kwargs or None, **kwargs)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    validate(args)
    set_threads(args.threads)
    with contextlib.ExitStack() as stack:
        if args.workers > 1 or args.ray_address:  # one Ray runtime for every cell
            from rlpack.distributed import ray_runtime

            stack.enter_context(ray_runtime(args.ray_address, args.workers))
        return _main(args)


def _main(args: argparse.Namespace) -> dict:
    out = pathlib.Path(args.out)
    start = time.perf_counter()
    datasets = [load_dataset(d, args.first, args.num, seed=args.seed, bin_size=args.bin)
                for d in args.data]
    results = []
    for data in datasets:
        results.append(run_policy(args, args.policy, data, args.policy_kwargs, bin_size=args.bin,
                                  buffer_size=args.buffer_size, rotations=args.rotations,
                                  rules=args.rules, lookahead=args.lookahead,
                                  backend=args.backend, device=args.device,
                                  progress=not args.no_progress))
    cells = [r.to_json() for r in results]
    env_kw = dict(bin_size=args.bin, buffer_size=args.buffer_size, rotations=args.rotations,
                  rules=args.rules, lookahead=args.lookahead, backend=args.backend,
                  device=args.device)
    summary = {
        "config": {"policy": args.policy, "checkpoint": args.checkpoint,
                   "policy_kwargs": args.policy_kwargs, "data": args.data, "first": args.first,
                   "num": args.num, "seed": args.seed, "bin": list(args.bin),
                   "buffer_size": args.buffer_size, "rotations": args.rotations,
                   "lookahead": args.lookahead, "rules": args.rules, "backend": args.backend,
                   "device": args.device, "against": args.against,
                   "against_kwargs": args.against_kwargs, "workers": args.workers},
        "oracle": any(r.oracle for r in results),
        "cells": cells,
        "wall_time_s": time.perf_counter() - start,
        "versions": versions(),
    }
    episodes = [e for r in results for e in r.episodes]
    if args.physics:
        from rlpack.physics import check_episodes, summarize

        for cell, result in zip(cells, results):
            reports = check_episodes(result.episodes, mode="incremental")
            for episode, report in zip(result.episodes, reports):
                episode["physically_stable"] = bool(report["stable"])  # the same dicts as `episodes`
            cell["physics"] = summarize(reports)
    # the main results are on disk before the comparison runs
    write_jsonl(out / "placements.jsonl", episodes)
    write_json(out / "results.json", summary)
    if args.against:
        for cell, data, result in zip(cells, datasets, results):
            other = run_policy(args, args.against, data, args.against_kwargs, **env_kw)
            cell["against"] = {"policy": args.against, **other.summary(),
                               "difference": paired_difference(result, other)}
        summary["wall_time_s"] = time.perf_counter() - start
        write_json(out / "results.json", summary)

    print(f"avg packed items / space utilisation % (± standard error), rules {args.rules}, "
          f"bin {'x'.join(map(str, args.bin))}, {args.num} sequences from index {args.first}")
    label = f"{args.policy} (ORACLE)" if summary["oracle"] else args.policy
    print(format_table(label, args.rotations, args.buffer_size, cells))
    for cell in cells if args.against else []:
        gap = cell["against"]["difference"]
        print(f"{cell['dataset']}: minus {args.against} "
              f"({100 * cell['against']['mean']['utilization']:.1f}%) = "
              f"{100 * gap['mean']:+.2f} points (paired ±{100 * gap['stderr']:.2f}); "
              f"wins / ties / losses {gap['wins']} / {gap['ties']} / {gap['losses']}")
    if args.physics:
        print("physically stable (MuJoCo, incremental): " + ", ".join(
            f"{c['dataset']} {100 * c['physics']['stable_fraction']:.1f}%" for c in cells))
    if not args.no_check:
        n = check_plans(out / "placements.jsonl", args.rules)
        print(f"replayed {n} episodes from {out / 'placements.jsonl'}: counts and utilisation match")
    if args.render > 0:
        from rlpack.render import render_episode

        for rec in episodes[:args.render]:
            stem = f"{pathlib.Path(rec['dataset']).stem}_{rec['sequence_index']}"
            print(f"wrote {render_episode(rec, out / f'{stem}.png')}")
    for count, suffix in ((args.gif, "gif"), (args.html, "html")):
        for rec in episodes[:count]:
            stem = f"{pathlib.Path(rec['dataset']).stem}_{rec['sequence_index']}"
            if suffix == "gif":
                from rlpack.viz import write_episode_gif as write
            else:
                from rlpack.viz import export_html as write
            print(f"wrote {write(rec, out / f'{stem}.{suffix}')}")
    print(f"wrote {out / 'results.json'} and {out / 'placements.jsonl'}")
    return summary


if __name__ == "__main__":
    from rlpack.distributed import RayNotInstalledError

    try:
        main()
    except (FileNotFoundError, FileExistsError, ValueError, RayNotInstalledError) as error:
        sys.exit(f"error: {error}")
