"""Distil a cell's search into its network: the paper's search loop, offline.

The cell's committed network plays greedily on generated training sequences; at every
state it reaches, the tables' value-leaf search (non-oracle, ``--simulations`` a decision,
its leaves scored by the cell's value file) labels the state with its root visit
distribution (DAgger, Ross et al. 2011: the states are the network's own; the paper's
Eq. 2 fits the network's policy to the search's visits). Labels are written a chunk of
episodes at a time (``RUN/labels/chunk_NNNN.pt``, atomically), so a stopped collection
goes on with ``--resume`` and nothing collected is lost. Then the network's policy is
fitted to the visits (``fit_policy(target="mcts_policy")``; ``--target action``: to the
search's move, one-hot; ``--departure-weight W`` weighs the states where the search's move
is not the network's W times the others), an epoch at a time; after
each epoch the network is scored greedily on held-out generated sequences (the training
runs' held-out seed, never a test file), and the best of the start and the epochs is
written as ``RUN/network_best.pt``, only when an epoch beats the start (a fit run again
replaces the last fit's candidate)::

    python recipes/distill_search.py --cell rs_k1_b1 --episodes 2000 --collect-minutes 55
    python recipes/distill_search.py --cell rs_k1_b1 --resume --collect-minutes 0  # fit again
    # a second thread labels later chunks of the same labels beside the first
    python recipes/distill_search.py --cell rs_k1_b1 --resume --episodes 3000 --first-chunk 20
    # the tables' halving row as the teacher (100 simulations, rollout leaves)
    python recipes/distill_search.py --cell cut1_k0_b3 --teacher halving --episodes 2500

``--archive DIR`` also keeps every chunk compressed in ``DIR`` (``chunk_NNNN.npz``, exact,
with the labels' ``labels.json``), a folder that can be committed: ``--resume`` on a new
checkout restores the chunks from it before it labels more. ``--epochs 0`` labels (and
archives) only, with no fit::

    python recipes/distill_search.py --cell cut1_k0_b3 --teacher halving --seed 39 --resume \
        --episodes 2500 --epochs 0 --archive docs/studies/labels/cut1_k0_b3_halving_s39

``--teacher`` picks the search (:data:`TEACHERS`): ``value``, the value-leaf PUCT search
above (the default), or ``halving``, the cell's sequential-halving row of the tables
(``cell_results.search_setting("halving", cell)``, the network's greedy rollouts as leaves).

A candidate is then judged like any other (``docs/training.md``): paired against the
committed network on fresh generated sequences (``recipes/evaluate.py --against``) and
adopted with ``recipes/adopt_network.py``.
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import shlex
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # the sibling recipe

from cell_results import (CELLS, cell_env, file_digest, item_model, search_kwargs, search_setting,  # noqa: E402
                          value_file)

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from rlpack.algorithms.common import network_record  # noqa: E402
from rlpack.algorithms.imitation import TeacherLabels, fit_policy  # noqa: E402
from rlpack.algorithms.value_fit import policy_episodes  # noqa: E402
from rlpack.atomic import read_npz, torch_save, write_json, write_npz  # noqa: E402
from rlpack.data import make_sequences, pad_sequences  # noqa: E402
from rlpack.envs import PackingEnv  # noqa: E402
from rlpack.evaluation import evaluate, load_dataset, set_threads  # noqa: E402
from rlpack.models import NetworkPolicy, load_network, observation_keys, save_checkpoint  # noqa: E402
from rlpack.models.precision import resolve_precision  # noqa: E402
from rlpack.planners import make_mcts  # noqa: E402

# ---------------------------------------------------------------- config
SEED = 37  # generated training sequences: a training seed no run has used (0..36 are spent)
EVAL_SEED = 1_000_003  # the training runs' held-out generated sequences (selection only)
EVAL_NUM = 200
#: --teacher -> (its simulations a decision, the tables' budget; its leaves; its root selection)
TEACHERS = {"value": (1000, "utilization", "puct"), "halving": (100, "rollout", "halving")}
CHUNK = 100  # episodes searched side by side (one batch of trees), and written, at a time
EPOCHS = 4
BATCH = 256
LR = 1e-4
LR_DECAY = 0.7  # per epoch
#: --target -> the labels' key fit_policy fits: the search's visit distribution (the paper's
#: Eq. 2 policy target) or the move it played (one-hot: a greedy student's own kind of target)
TARGETS = {"visits": "mcts_policy", "action": "search_action"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell", required=True, choices=list(CELLS))
    p.add_argument("--episodes", type=int, default=2000, help="episodes to label in all")
    p.add_argument("--collect-minutes", type=float, default=60.0,
                   help="label no chunk that would end past this, by the last chunk's time (0: fit what is there)")
    p.add_argument("--teacher", choices=list(TEACHERS), default="value",
                   help="the labelling search: value-leaf PUCT, or the tables' halving row (rollout leaves)")
    p.add_argument("--simulations", type=int, default=None, help="default: the teacher's (TEACHERS)")
    p.add_argument("--chunk", type=int, default=CHUNK, help="episodes searched side by side and written at a time")
    p.add_argument("--first-chunk", type=int, default=0,
                   help="label chunks from this index on (a second process on the same labels takes later chunks)")
    p.add_argument("--eval-num", type=int, default=EVAL_NUM, help="held-out generated sequences")
    p.add_argument("--epochs", type=int, default=EPOCHS, help="0: label (and archive) only, no fit")
    p.add_argument("--lr", type=float, default=LR)
    p.add_argument("--target", choices=list(TARGETS), default="visits",
                   help="what the policy fits: the search's root visits (the paper's) or its move, one-hot")
    p.add_argument("--departure-weight", type=float, default=1.0,
                   help="weight of the states where the search's move is not the network's (1: all equal)")
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--run-dir", type=pathlib.Path, default=None, help="default runs/distill_CELL")
    p.add_argument("--resume", action="store_true", help="keep the chunks already in the run (or the archive)")
    p.add_argument("--archive", type=pathlib.Path, default=None,
                   help="a folder to keep the chunks in too, compressed, and to restore missing ones from")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.simulations is None:
        args.simulations = TEACHERS[args.teacher][0]
    if args.chunk < 1 or args.episodes < args.chunk or args.episodes % args.chunk:
        p.error(f"--episodes must be a positive multiple of --chunk {args.chunk}, got {args.episodes}")
    if not 0 <= args.first_chunk < args.episodes // args.chunk:
        p.error(f"--first-chunk must be in [0, {args.episodes // args.chunk}), got {args.first_chunk}")
    if min(args.simulations, args.eval_num) < 1 or args.epochs < 0 or args.lr <= 0:
        p.error("--simulations and --eval-num must be >= 1, --epochs >= 0 and --lr > 0")
    if not args.departure_weight > 0:
        p.error(f"--departure-weight must be > 0, got {args.departure_weight}")
    return args


def teacher_kwargs(cell, source: pathlib.Path, teacher: str, simulations: int) -> dict:
    """The MCTS arguments of a ``teacher`` (:data:`TEACHERS`) over the network ``source``:
    non-oracle, unseen items from the cell's training frequencies, as in the tables' rows."""
    _, leaves, root = TEACHERS[teacher]
    value = {"leaf_eval": leaves, "value_checkpoint": str(value_file(cell, source))} if leaves == "utilization" else {}
    return search_kwargs(cell, source, simulations, item_model(cell, "training"), **value,
                         **search_setting(root, cell.name))


def label_chunk(cell, net, planner: dict, keys: list[str], first: int, num: int, seed: int):
    """The network's greedy episodes on generated sequences ``first .. first + num - 1``,
    every state labelled by the search: ``keys``, ``action_mask``, ``mcts_policy`` (the
    search's visits), ``search_action`` (its move) and ``network_action``, flat over the states."""
    seqs = pad_sequences(make_sequences(cell.data, num, first=first, seed=seed))
    env = PackingEnv(batch_size=num, sequences=seqs, **cell_env(cell))
    labeller = TeacherLabels(NetworkPolicy(net), make_mcts(env, **planner),
                             label_keys=("action", "mcts_policy"))
    state_keys = list(dict.fromkeys([*keys, "action_mask"]))
    data = policy_episodes(env, labeller, state_keys, written=("teacher_mcts_policy", "teacher_action", "action"))
    data = data.rename_key_("teacher_mcts_policy", "mcts_policy").rename_key_(
        "teacher_action", "search_action").rename_key_("action", "network_action")
    return data.select(*state_keys, "mcts_policy", "search_action", "network_action")  # a chunk's format


def chunk_names(folder: pathlib.Path, suffix: str) -> set[str]:
    """The chunk names (``chunk_NNNN``) ``folder`` holds as ``*.suffix`` files."""
    return {p.stem for p in folder.glob(f"chunk_*.{suffix}")}


def archive_chunks(labels: pathlib.Path, archive: pathlib.Path) -> int:
    """Write each chunk of ``labels`` that ``archive`` lacks to ``archive/chunk_NNNN.npz``
    (compressed, exact); the number written."""
    new = sorted(chunk_names(labels, "pt") - chunk_names(archive, "npz"))
    for name in new:
        data = torch.load(labels / f"{name}.pt", weights_only=False)
        write_npz(archive / f"{name}.npz", dict(data.items()))
    return len(new)


def restore_chunks(archive: pathlib.Path, labels: pathlib.Path) -> int:
    """Write each chunk of ``archive`` that ``labels`` lacks back as ``labels/chunk_NNNN.pt``
    (the collector's own format); the number restored."""
    new = sorted(chunk_names(archive, "npz") - chunk_names(labels, "pt"))
    for name in new:
        tensors = read_npz(archive / f"{name}.npz")
        states = next(iter(tensors.values())).shape[0]
        torch_save(TensorDict(tensors, batch_size=[states]), labels / f"{name}.pt")
    return len(new)


def distilled_record(source: pathlib.Path, args: argparse.Namespace, run: pathlib.Path, states: int,
                     updates: int, seconds: float, argv: list[str] | None) -> dict:
    """A distilled network file's record, like a training run's
    (``rlpack.algorithms.common.RECORD_KEYS``): the search loop as the last stage (non-oracle,
    the training frequencies' unseen items; ``states`` searched frames, ``updates`` fit steps)
    on top of the record of ``source``, the network it started from (``earlier``)."""
    _, leaves, root = TEACHERS[args.teacher]
    config = {"init_network": str(source), "rl_iterations": 0, "oracle": False, "item_model": "training",
              "simulations": args.simulations, "leaf_eval": leaves, "root_selection": root, "play": "network",
              "policy_target": args.target, "departure_weight": args.departure_weight, "lr": args.lr,
              "seed": args.seed, "run_dir": str(run)}
    return {"algorithm": "search distillation", "frames": states, "updates": updates,
            "train_seconds": seconds, "config": config, "earlier": network_record(source),
            "init_network_sha256": file_digest(source),
            "command": shlex.join(["python", "recipes/distill_search.py", *(argv or sys.argv[1:])])}


def held_out(cell, net, num: int) -> float:
    """Mean utilisation of ``net``, greedy, on ``num`` held-out generated sequences."""
    data = load_dataset(cell.data, 1, num, seed=EVAL_SEED)
    return float(evaluate(NetworkPolicy(net), data, **cell_env(cell)).summary()["mean"]["utilization"])


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    set_threads(args.threads)
    cell = CELLS[args.cell]
    run = args.run_dir or pathlib.Path("runs") / f"distill_{cell.name}"
    labels = run / "labels"
    for folder, suffix, flag in ((labels, "pt", "--run-dir"), (args.archive, "npz", "--archive")):
        if folder is not None and chunk_names(folder, suffix) and not args.resume:
            raise SystemExit(f"{folder} already holds chunks: pass --resume to keep them, or another {flag}")
    labels.mkdir(parents=True, exist_ok=True)
    source = cell.network_path
    net = load_network(source).set_precision(resolve_precision("auto"))
    keys = observation_keys(net)
    planner = teacher_kwargs(cell, source, args.teacher, args.simulations)

    meta = {"cell": cell.name, "network_sha256": file_digest(source), "simulations": args.simulations,
            "chunk": args.chunk, "seed": args.seed}
    if args.teacher != "value":  # labels of the value teacher written before --teacher keep their meta
        meta["teacher"] = args.teacher
    for folder in (labels, args.archive) if args.archive else (labels,):
        meta_path = folder / "labels.json"
        if meta_path.exists() and json.loads(meta_path.read_text()) != meta:
            raise SystemExit(f"{folder} was labelled with {meta_path.read_text()}; this run asks for {meta}: "
                             f"pass the same settings, or another folder")
        write_json(meta_path, meta)
    if args.archive and (restored := restore_chunks(args.archive, labels)):
        print(f"{cell.name}: {restored} chunks restored from {args.archive}", flush=True)

    t0, last_chunk_s = time.perf_counter(), 0.0
    for index in range(args.first_chunk, args.episodes // args.chunk):
        path = labels / f"chunk_{index:04d}.pt"
        if path.exists():
            continue
        if time.perf_counter() - t0 + last_chunk_s > 60 * args.collect_minutes:
            break  # the next chunk would end past the budget
        chunk_t0 = time.perf_counter()
        data = label_chunk(cell, net, planner, keys, index * args.chunk, args.chunk, args.seed)
        data.set("label_seconds", torch.full((data.shape[0],), (time.perf_counter() - chunk_t0) / data.shape[0]))
        torch_save(data, path)
        last_chunk_s = time.perf_counter() - chunk_t0
        agree = float((data["search_action"] == data["network_action"]).float().mean())
        print(f"{cell.name}: chunk {index}: {data.shape[0]} states, the search agrees with the "
              f"network at {agree:.3f}, {(time.perf_counter() - t0) / 60:.1f} min", flush=True)
        if args.archive:
            archive_chunks(labels, args.archive)
    if args.archive:
        archive_chunks(labels, args.archive)  # a side-by-side collector's chunks, and earlier ones
    chunks = sorted(labels.glob("chunk_*.pt"))
    if not chunks:
        raise SystemExit(f"no labels in {labels} to fit")
    if args.epochs == 0:
        print(f"{cell.name}: {len(chunks)} chunks labelled; --epochs 0: no fit", flush=True)
        return {"cell": cell.name, "teacher": args.teacher, "episodes": len(chunks) * args.chunk}
    data = torch.cat([torch.load(c, weights_only=False) for c in chunks])
    departed = (data["search_action"] != data["network_action"]).reshape(-1)
    data.set("weight", 1.0 + (args.departure_weight - 1.0) * departed.float())
    agree = 1.0 - float(departed.float().mean())
    labelling_s = float(data["label_seconds"].sum())  # every chunk's, over resumes
    print(f"{cell.name}: fitting {data.shape[0]} states of {len(chunks) * args.chunk} episodes "
          f"(the search agrees with the network at {agree:.3f})", flush=True)

    (run / "network_best.pt").unlink(missing_ok=True)  # a candidate is this fit's, or none
    start = held_out(cell, net, args.eval_num)
    print(f"{cell.name}: held-out start {100 * start:.2f}%", flush=True)
    fitted, best, best_epoch, curve, updates = copy.deepcopy(net), start, 0, [start], 0
    fit_t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(args.seed)
    for epoch in range(1, args.epochs + 1):
        stats = fit_policy(fitted, data, epochs=1, batch_size=BATCH, lr=args.lr * LR_DECAY ** (epoch - 1),
                           generator=gen, target=TARGETS[args.target], weight="weight")
        score = held_out(cell, fitted, args.eval_num)
        curve.append(score)
        print(f"{cell.name}: epoch {epoch}: loss {stats['pretrain/loss']:.4f}, agrees with the "
              f"search's top {stats['pretrain/accuracy']:.3f}; held-out {100 * score:.2f}%", flush=True)
        if score > best:
            best, best_epoch = score, epoch
            record = distilled_record(source, args, run, states=int(data.shape[0]),
                                      updates=updates + int(stats["pretrain/updates"]),
                                      seconds=labelling_s + time.perf_counter() - fit_t0, argv=argv)
            save_checkpoint(run / "network_best.pt", copy.deepcopy(fitted).set_precision(None), **record,
                            distilled={"episodes": len(chunks) * args.chunk, "epoch": epoch,
                                       "held_out": score, "held_out_start": start})
        updates += int(stats["pretrain/updates"])
    summary = {"cell": cell.name, "network": str(source), "teacher": args.teacher, "simulations": args.simulations,
               "states": int(data.shape[0]), "episodes": len(chunks) * args.chunk, "search_agrees": agree,
               "held_out_curve": curve, "best_epoch": best_epoch, "target": args.target,
               "departure_weight": args.departure_weight, "eval_num": args.eval_num,
               "lr": args.lr, "lr_decay": LR_DECAY,
               "labelling_minutes": round(labelling_s / 60, 1)}
    write_json(run / "distill.json", summary)
    print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()
