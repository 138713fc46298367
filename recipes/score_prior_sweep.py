"""Sweep the weight of ``best``'s ranking added to a cell's network logits, on generated sequences.

A committed network gains ``best``'s ranking planes (``PackingNet.with_score_planes``)
with ``score_prior`` = each weight: its logits plus that weight times the ranking, so
0 is the network as it is and a large weight is ``best``. Each weight is played greedily
on held-out generated sequences (the search sweep's seed, never Zhao's test files nor a
seed an adoption rule spends) and paired against ``best`` and against the network::

    python recipes/score_prior_sweep.py --cell cut2_k0_b3 --priors 4,8,16,32

It prints a line per weight and merges them into ``--out`` (default
``docs/studies/score_prior_sweep.json``, keyed by cell, weight, sequences and network).
The weight a run starts from (``train.py --net-score-prior``) is chosen here.

``--network FILE`` sweeps another network file of the cell (a run's ``network_best.pt``,
a file under ``docs/results/networks/history/``) in place of the committed one.

``--write FILE`` (one weight) writes that blend as a network file instead of playing
it: the committed network's record travels with it as ``earlier`` (its stages, minutes,
frames), its ``config`` names the start (``init_network``) and the weight, and its
``command`` is the line that wrote it, so a blend confirmed by a rule can be adopted
(``adopt_network.py``) and its rows say how it was made::

    python recipes/score_prior_sweep.py --cell cut1_k0_b1 --priors 4 --write /tmp/blend.pt
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import CELLS, cell_env, file_digest  # noqa: E402

from rlpack.algorithms.common import network_record  # noqa: E402
from rlpack.atomic import merge_row  # noqa: E402
from rlpack.cli import optional_path  # noqa: E402
from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads  # noqa: E402
from rlpack.envs import PackingEnv  # noqa: E402
from rlpack.models import load_network, save_checkpoint  # noqa: E402
from rlpack.models.checkpoint import check_network_fits  # noqa: E402

HELD_OUT_SEED = 424242  # recipes/search_sweep.py's
OUT = pathlib.Path("docs/studies/score_prior_sweep.json")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell", required=True, choices=list(CELLS))
    p.add_argument("--priors", default="4,8,16,32", help="comma-separated weights")
    p.add_argument("--num", type=int, default=300, help="generated sequences")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--network", type=pathlib.Path, default=None, metavar="FILE",
                   help="the network to blend (default: the cell's committed network)")
    p.add_argument("--out", type=optional_path, default=OUT, help="results file ('' = none)")
    p.add_argument("--write", type=pathlib.Path, default=None, metavar="FILE",
                   help="write the blend of the one weight in --priors to FILE, play nothing")
    args = p.parse_args(argv)
    try:
        args.priors = [float(w) for w in args.priors.split(",")]
    except ValueError:
        p.error(f"--priors must be comma-separated numbers, got {args.priors!r}")
    if args.write is not None and len(args.priors) != 1:
        p.error(f"--write takes one weight in --priors, got {len(args.priors)}")
    cell = CELLS[args.cell]
    args.network = cell.network_path if args.network is None else args.network
    if not args.network.is_file():
        p.error(f"--network {args.network}: no such file")
    net = load_network(args.network)
    try:
        check_network_fits(net.shape, PackingEnv(**cell_env(cell)), args.network)
    except ValueError as e:
        p.error(f"--network for --cell {cell.name}: {e}")
    if net.config.score_planes:
        p.error(f"--network {args.network} already reads {net.config.score_planes!r}'s ranking "
                f"(score_prior {net.config.score_prior:g}); the sweep blends networks that read none")
    return args


def write_blend(network: pathlib.Path, prior: float, path: pathlib.Path, command: str = "") -> pathlib.Path:
    """The network file at ``network`` plus ``prior`` times ``best``'s ranking on its
    logits, written to ``path`` with ``network``'s record as ``earlier`` (no training:
    zero frames and seconds of its own)."""
    net = load_network(network).with_score_planes("best", prior=prior)
    config = {"init_network": str(network), "net_score_planes": "best", "net_score_prior": prior,
              "rl_iterations": 0}
    return save_checkpoint(path, net, algorithm="score-prior blend", frames=0, train_seconds=0.0,
                           config=config, earlier=network_record(network), command=command)


def _line(d: dict) -> str:
    return f"{100 * d['mean']:+.2f} ± {100 * d['stderr']:.2f} ({d['wins']} / {d['ties']} / {d['losses']})"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    set_threads(args.threads)
    cell, network = CELLS[args.cell], args.network
    if args.write is not None:
        command = (f"python recipes/score_prior_sweep.py --cell {cell.name} --priors {args.priors[0]:g} "
                   + ("" if network == cell.network_path else f"--network {network} ")
                   + f"--write {args.write}")
        print(f"wrote {write_blend(network, args.priors[0], args.write, command)}")
        return
    env = cell_env(cell)
    data = load_dataset(cell.data, 0, args.num, seed=args.seed)
    best = evaluate("best", data, **env)
    alone = evaluate("network", data, policy_kwargs={"checkpoint": str(network)}, **env)
    print(f"{cell.name}: best {100 * best.summary()['mean']['utilization']:.2f}%, network "
          f"{100 * alone.summary()['mean']['utilization']:.2f}%", flush=True)
    digest = file_digest(network)
    with tempfile.TemporaryDirectory() as tmp:
        for prior in args.priors:
            path = pathlib.Path(tmp) / f"prior_{prior}.pt"
            write_blend(network, prior, path)
            blend = evaluate("network", data, policy_kwargs={"checkpoint": str(path)}, **env)
            vs_best, vs_net = paired_difference(blend, best), paired_difference(blend, alone)
            print(f"{cell.name} prior {prior:g}: {100 * blend.summary()['mean']['utilization']:.2f}%, "
                  f"- best {_line(vs_best)}, - network {_line(vs_net)}", flush=True)
            if args.out is not None:
                record(args.out, {"cell": cell.name, "score_prior": prior,
                                  "sequences": f"{args.num} generated {cell.data}, seed {args.seed}",
                                  "network": str(network), "network_sha256": digest,
                                  "best": best.summary()["mean"]["utilization"],
                                  "network_alone": alone.summary()["mean"]["utilization"],
                                  "blend": blend.summary()["mean"]["utilization"],
                                  "blend_minus_best": vs_best, "blend_minus_network": vs_net})


def record(path: pathlib.Path, row: dict) -> None:
    """Merge ``row`` into the results file (same cell, weight, sequences and network replace)."""
    merge_row(path, row, ("cell", "score_prior", "sequences", "network", "network_sha256"),
              "recipes/score_prior_sweep.py: a committed network plus best's ranking times a "
              "weight, greedy, on held-out generated sequences")


if __name__ == "__main__":
    main()
