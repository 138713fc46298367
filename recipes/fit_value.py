"""Fit a cell's value network for the search's leaves: the utilisation its network's episodes end at.

The cell's committed network plays greedily on generated sequences of its data set
(never Zhao's files; a seed no table or adoption rule spends); every decision's state is
labelled with the utilisation that episode ended at, and the network's value trunk and
head (started afresh) are regressed on those labels (``rlpack.algorithms.value_fit``).
The policy is untouched. The file is the search's ``value_checkpoint`` (``leaf_eval="utilization"``).
With ``--player search`` the episodes are played by the cell's value-leaf search instead
(the tables' non-oracle search, ``--simulations`` a decision, its leaves scored by the
cell's current value file), so the labels include the departures from the network that
the search makes. With ``--player departures`` the network's own episodes are joined by as
many more in which it departs once, at a decision drawn in ``[0, --depart-within)``, to one
of its next ``--considered - 1`` choices (``DepartingPolicy``); of those only the decisions
after the departure are kept (``after_departures``), so every label is still the network's
outcome from its state, now on the states a search's alternatives lead to. With ``--player
siblings`` each of ``--episodes`` more sequences is played ``--considered`` times, copy ``k``
taking the network's ``k``-th choice at one drawn decision (``sibling_groups``): the copies
share their future, so their outcomes differ by that decision alone; after the plain fit
(on the network's episodes and the copies' later decisions) the value is fitted to the
siblings' differences too (``fit_sibling_differences``), and the held-out siblings' ranking
is printed before and after, and for ``--compare`` value files::

    python recipes/fit_value.py --cell cut1_k0_b1
    python recipes/search_sweep.py --cell cut1_k0_b1 --set "" \\
        --set leaf_eval=utilization,value_checkpoint=docs/results/networks/values/cut1_k0_b1.pt
    python recipes/cell_results.py --cells cut1_k0_b1 --simulations 100 --leaf-eval utilization
    python recipes/fit_value.py --cell cut1_k0_b1 --player search  # -> values/cut1_k0_b1_search.pt
    python recipes/fit_value.py --cell cut1_k0_b1 --player departures  # -> values/cut1_k0_b1_departures.pt
    python recipes/fit_value.py --cell cut1_k0_b1 --player siblings  # -> values/cut1_k0_b1_siblings.pt

It prints the held-out error before and after (and the share of the outcome's variance
explained) and writes ``--out`` (default ``docs/results/networks/values/CELL.pt``) with
``value_target``, the network it was fitted from (and its digest), the fit's figures and
this command.
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import (CELLS, VALUE_DIR, cell_env, file_digest, item_model, search_kwargs,  # noqa: E402
                          value_file)

import torch  # noqa: E402

from rlpack.algorithms.value_fit import (DepartingPolicy, after_departures, fit_sibling_differences,  # noqa: E402
                                         fit_value, policy_episodes, sibling_error, sibling_groups,
                                         value_error)
from rlpack.data import make_sequences, pad_sequences  # noqa: E402
from rlpack.envs import PackingEnv  # noqa: E402
from rlpack.evaluation import set_threads  # noqa: E402
from rlpack.models import (VALUE_TARGET, NetworkPolicy, PackingNet, load_network, load_value_network,  # noqa: E402
                           observation_keys, save_checkpoint)
from rlpack.models.precision import resolve_precision  # noqa: E402
from rlpack.planners import make_mcts  # noqa: E402

# ---------------------------------------------------------------- config
SEED = 7000003  # generated sequences of the fit: not training's (0 and up), held-out's, nor a rule's
EPISODES = 3000  # training episodes (15-20 decisions each at b=1: ~55,000 states)
VALID = 300  # held-out episodes, the next sequences of the same seed
EPOCHS = 4
BATCH = 256
LR = 1e-3
LR_DECAY = 0.5  # per epoch
CHUNK = 500  # episodes played in one batched env
DEPART_WITHIN = 20  # --player departures: the departing decision is drawn in [0, this)
CONSIDERED = 4  # --player departures / siblings: the network's first choice and its next three
DIFFERENCE_WEIGHT = 10.0  # --player siblings: the siblings' differences against the plain squared error


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell", required=True, choices=list(CELLS))
    p.add_argument("--network", type=pathlib.Path, default=None,
                   help="the network that plays and whose value is fitted (default: the cell's)")
    p.add_argument("--episodes", type=int, default=EPISODES)
    p.add_argument("--valid", type=int, default=VALID)
    p.add_argument("--epochs", type=int, default=EPOCHS)
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help="default: values/CELL.pt (values/CELL_PLAYER.pt with another --player)")
    p.add_argument("--player", choices=["network", "search", "departures", "siblings"], default="network",
                   help="who plays the episodes: the network, greedy, the cell's value-leaf search, "
                        "the network plus as many episodes with one departure each, or the network "
                        "plus sibling copies of as many more (fitted to their differences too)")
    p.add_argument("--simulations", type=int, default=100, help="--player search: per decision")
    p.add_argument("--depart-within", type=int, default=DEPART_WITHIN,
                   help="--player departures: the departing decision is drawn in [0, this)")
    p.add_argument("--considered", type=int, default=CONSIDERED,
                   help="--player departures: the departures pick among the network's next this - 1; "
                        "siblings: copies a group")
    p.add_argument("--difference-weight", type=float, default=DIFFERENCE_WEIGHT,
                   help="--player siblings: the weight of the siblings' differences")
    p.add_argument("--sibling-epochs", type=int, default=None,
                   help="--player siblings: epochs of the siblings' fit (default: --epochs)")
    p.add_argument("--compare", type=pathlib.Path, nargs="*", default=[],
                   help="--player siblings: value files whose held-out sibling ranking is printed too")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if min(args.episodes, args.valid, args.epochs, args.simulations, args.depart_within) < 1:
        p.error("--episodes, --valid, --epochs, --simulations and --depart-within must be >= 1")
    if args.sibling_epochs is None:
        args.sibling_epochs = args.epochs
    if args.sibling_epochs < 1:
        p.error(f"--sibling-epochs must be >= 1, got {args.sibling_epochs}")
    if not args.difference_weight >= 0:
        p.error(f"--difference-weight must be >= 0, got {args.difference_weight}")
    if args.considered < 2:
        p.error(f"--considered must be >= 2 (the network's choice and an alternative), got {args.considered}")
    return args


def with_fresh_value(net: PackingNet, seed: int) -> PackingNet:
    """``net``'s policy with a freshly initialised value trunk and head (seeded). A cell's
    value part was never fitted to anything a leaf needs, and the RL stage's weight decay
    shrinks it towards dead units: starting it again is what lets the fit move it."""
    with torch.random.fork_rng():  # the fresh weights come from ``seed``, torch's stream is untouched
        torch.manual_seed(seed)
        full = PackingNet(net.shape, net.config)
    policy = {k: v for k, v in net.state_dict().items() if k.startswith("policy_")}
    missing, unexpected = full.load_state_dict(policy, strict=False)
    assert not unexpected and all(k.startswith("value_") for k in missing), (missing, unexpected)
    return full


def chunk_envs(cell, first: int, num: int, seed: int):
    """Generated sequences ``first .. first + num - 1`` of the cell's data set, in chunks of
    :data:`CHUNK`: for each, a callable making a fresh env of that chunk (the same sequences
    each call)."""
    for start in range(first, first + num, CHUNK):
        seqs = pad_sequences(make_sequences(cell.data, min(CHUNK, first + num - start), first=start, seed=seed))
        yield lambda seqs=seqs: PackingEnv(batch_size=len(seqs), sequences=seqs, **cell_env(cell))


def episodes(cell, make_policy, keys: list[str], first: int, num: int, seed: int):
    """``policy_episodes`` of ``make_policy(env)`` on generated sequences ``first .. first +
    num - 1``, in chunks (one env a chunk)."""
    parts = []
    for make_env in chunk_envs(cell, first, num, seed):
        env = make_env()
        parts.append(policy_episodes(env, make_policy(env), keys))
    return torch.cat(parts)


def departure_episodes(cell, net: PackingNet, keys: list[str], first: int, num: int, seed: int,
                       within: int, considered: int):
    """The decisions after one departure an episode (:class:`DepartingPolicy`, each episode's
    decision drawn uniformly in ``[0, within)``), on generated sequences ``first ..``."""
    parts, gen = [], torch.Generator().manual_seed(seed)
    for i, make_env in enumerate(chunk_envs(cell, first, num, seed)):
        env = make_env()
        departures = torch.randint(0, within, env.batch_size, generator=gen)
        policy = DepartingPolicy(net, departures, considered=considered, seed=seed + first + i * CHUNK)
        parts.append(after_departures(policy_episodes(env, policy, keys), departures))
    return torch.cat(parts)


def sibling_episodes(cell, net: PackingNet, keys: list[str], first: int, num: int, seed: int,
                     within: int, considered: int):
    """:func:`sibling_groups` on generated sequences ``first .. first + num - 1`` (each
    episode's departing decision drawn uniformly in ``[0, within)``), in chunks: ``(groups, later)``."""
    groups, later, gen = [], [], torch.Generator().manual_seed(seed)
    for make_env in chunk_envs(cell, first, num, seed):
        departures = torch.randint(0, within, make_env().batch_size, generator=gen)
        chunk_groups, chunk_later = sibling_groups(make_env, net, keys, departures, considered)
        groups.append(chunk_groups)
        later.append(chunk_later)
    return torch.cat(groups), torch.cat(later)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    set_threads(args.threads)
    cell = CELLS[args.cell]
    source = args.network or cell.network_path
    out = args.out or VALUE_DIR / f"{cell.name}{'' if args.player == 'network' else '_' + args.player}.pt"
    net = with_fresh_value(load_network(source), args.seed)
    net.set_precision(resolve_precision("auto"))
    keys = observation_keys(net)
    if args.player == "search":  # the tables' value-leaf search of this network (non-oracle)
        planner = search_kwargs(cell, source, args.simulations, item_model(cell, "training"),
                                leaf_eval="utilization", value_checkpoint=str(value_file(cell, source)))
        make_policy = lambda env: make_mcts(env, **planner)  # noqa: E731
    else:
        policy = NetworkPolicy(net)
        make_policy = lambda env: policy  # noqa: E731
    t0 = time.perf_counter()
    train = episodes(cell, make_policy, keys, 0, args.episodes, args.seed)
    valid = episodes(cell, make_policy, keys, args.episodes, args.valid, args.seed)
    if args.player == "departures":  # further sequences: after the held-out ones
        away = departure_episodes(cell, net, keys, args.episodes + args.valid, args.episodes, args.seed,
                                  args.depart_within, args.considered)
        print(f"{cell.name}: {train.shape[0]} decisions of the network's {args.episodes} episodes, "
              f"{away.shape[0]} after a departure in {args.episodes} more", flush=True)
        train = torch.cat([train, away])
    if args.player == "siblings":  # further sequences: after the held-out ones, then their own held-out
        groups, later = sibling_episodes(cell, net, keys, args.episodes + args.valid, args.episodes,
                                         args.seed, args.depart_within, args.considered)
        valid_groups, _ = sibling_episodes(cell, net, keys, 2 * args.episodes + args.valid, args.valid,
                                           args.seed, args.depart_within, args.considered)
        print(f"{cell.name}: {groups.shape[0]} sibling groups of {args.considered} copies "
              f"({int(groups['present'].sum())} copies present), {later.shape[0]} later decisions",
              flush=True)
        train = torch.cat([train, later.select(*train.keys())])
    play_s = time.perf_counter() - t0
    before = value_error(net, valid)
    print(f"{cell.name}: {train.shape[0]} decisions to fit "
          f"(mean final utilisation {float(train['final_utilization'].mean()):.4f}), played in "
          f"{play_s:.0f} s; held-out mse before {before['mse']:.5f} (variance {before['variance']:.5f})",
          flush=True)
    gen = torch.Generator().manual_seed(args.seed)
    stats = fit_value(net, train, epochs=args.epochs, batch_size=BATCH, lr=LR, generator=gen,
                      lr_decay=LR_DECAY)
    after = value_error(net, valid)
    print(f"{cell.name}: fit {stats['value/time_s']:.0f} s, train mse {stats['value/loss']:.5f}; "
          f"held-out mse {after['mse']:.5f}, explained {after['explained']:.3f}", flush=True)
    siblings = {}
    if args.player == "siblings":
        for path in args.compare:
            print(f"{cell.name}: held-out siblings, {path}: {_ranking(sibling_error(load_value_network(path), valid_groups))}")
        siblings["held_out_siblings_before"] = sibling_error(net, valid_groups)
        print(f"{cell.name}: held-out siblings after the plain fit: "
              f"{_ranking(siblings['held_out_siblings_before'])}", flush=True)
        siblings["siblings_fit"] = fit_sibling_differences(net, groups, epochs=args.sibling_epochs, generator=gen,
                                                           lr_decay=LR_DECAY,
                                                           difference_weight=args.difference_weight)
        siblings["held_out_siblings"] = sibling_error(net, valid_groups)
        after = value_error(net, valid)
        print(f"{cell.name}: held-out siblings after the siblings' fit "
              f"({siblings['siblings_fit']['value/time_s']:.0f} s): {_ranking(siblings['held_out_siblings'])}; "
              f"held-out mse {after['mse']:.5f}, explained {after['explained']:.3f}", flush=True)
    fit = {**stats, "play_s": play_s, "player": args.player,
           **({"simulations": args.simulations} if args.player == "search" else {}),
           **({"depart_within": args.depart_within, "considered": args.considered}
              if args.player in ("departures", "siblings") else {}),
           **({"difference_weight": args.difference_weight, "sibling_epochs": args.sibling_epochs, **siblings}
              if args.player == "siblings" else {}),
           "episodes": args.episodes, "valid_episodes": args.valid,
           "epochs": args.epochs, "batch_size": BATCH, "lr": LR, "lr_decay": LR_DECAY,
           "seed": args.seed, "held_out_before": before, "held_out": after}
    save_checkpoint(out, net.set_precision(None), value_target=VALUE_TARGET, cell=cell.name,
                    fitted_from=str(source), fitted_from_sha256=file_digest(source), fit=fit,
                    command=shlex.join(["python", "recipes/fit_value.py", *(argv or sys.argv[1:])]))
    print(f"wrote {out}", flush=True)
    return fit


def _ranking(error: dict) -> str:
    return (f"differences explained {error['explained']:.3f}, best copy agrees {error['best_agrees']:.3f} "
            f"(the network's choice {error['network_agrees']:.3f}; {int(error['groups'])} groups)")


if __name__ == "__main__":
    main()
