"""Score every table cell's committed network, paired against the best heuristic and under search.

For each cell of :data:`rlpack.algorithms.cells.CELLS` (``--cells`` picks some), the
network ``docs/results/networks/CELL.pt`` acts alone (greedy, non-oracle) on

* Zhao et al.'s test file, sequences 1..100 (the seed paper's protocol), and
* the same file's sequences 101..300 (never used for training or selection: every
  network trained on generated sequences and was selected on generated ones),

each paired against the ``best`` heuristic on the same sequences; with
``--simulations N`` (0 = skip) the non-oracle MCTS with the network as prior and
greedy network rollouts also plays 1..100, paired against the network alone; its unseen
items are drawn from the cell's generator's item frequencies (``--item-model training``,
1000 generated training sequences: what the robot may know of its supply), as the tails
of those sequences from the volume seen (``--item-model tails``; a row of its own) or
uniformly.
``--root-selection halving`` runs the same search with sequential halving at the root
(:data:`HALVING`, the setting chosen with ``recipes/search_sweep.py`` on generated
sequences, or a cell's own choice in :data:`HALVING_BY_CELL`) in its own row, beside the
paper's PUCT row. ``--workers N`` splits the search's 100 sequences across N Ray
processes, one thread each (:func:`rlpack.distributed.evaluate_split`; the search draws
its random numbers per part, so a split run is another sample of the same search).

Rows (network alone; search) go to ``docs/results/cells.json`` (the rows format of
``recipes/results_table.py``, merged cell by cell), the paired figures and each run's
training summary (stages, updates, frames, minutes from ``runs/CELL``) to
``docs/studies/cells.json``; ``docs/results.md`` is regenerated afterwards with
``python recipes/results_table.py --render-only``.

A network that continued from another (its config's ``init_network``: a further RL
stage, or the paper's search loop as the last stage) is also paired against the network
it started from, on both sets, and its training summary keeps the earlier run's as
``earlier``. ``--network PATH`` scores another network file in a cell's place (one cell;
e.g. a search-loop run's network before it replaces the committed one)::

    python recipes/cell_results.py                              # all cells, no search
    python recipes/cell_results.py --cells cut2_k0_b3 --simulations 100 --workers 2
    python recipes/cell_results.py --cells cut2_k0_b1 --simulations 100 --root-selection halving
    python recipes/cell_results.py --cells cut2_k0_b3 --simulations 100 --search-further --reuse-test
    python recipes/cell_results.py --cells cut1_k0_b1 --network runs/search_cut1_k0_b1/network_best.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pathlib
import shlex
import sys

from rlpack.algorithms.alphabpp import AlphaBPPConfig
from rlpack.algorithms.cells import CELLS, Cell, cell_config
from rlpack.atomic import locked, write_json
from rlpack.data import make_sequences
from rlpack.distributed import evaluate_split
from rlpack.evaluation import evaluate, load_dataset, paired_difference, set_threads, versions
from rlpack.models import load_checkpoint
from rlpack.models.precision import resolve_precision
from rlpack.planners import VALUE_FILE_LEAVES
from rlpack.planners.items import ItemModel, SequenceTails
from rlpack.training import read_metric
from rlpack.training.loop import MAY_CHANGE_ON_RESUME  # run control, not what is learnt

# ---------------------------------------------------------------- config
TEST = (1, 100)  # Zhao's sequences: the paper's protocol
FURTHER = (101, 200)  # 200 further sequences of the same files
ROWS = pathlib.Path("docs/results/cells.json")
STUDY = pathlib.Path("docs/studies/cells.json")
NETWORK_LABEL = "Trained network alone, greedy ({stages}; rlpack, {net} nets{reads}, CPU)"
ALPHABPP_LABEL = "AlphaBPP network, greedy ({stages}; rlpack, {net} nets{reads}, CPU)"  # last stage: search loop
DESCRIPTION = ("Each cell's committed network (docs/results/networks/CELL.pt), trained on "
               "generated sequences of that data set only and selected on held-out generated "
               "ones; greedy, non-oracle. Paired figures against 'best' and on Zhao's sequences "
               "101..300: docs/studies/cells.json.")
SEARCH_LABEL = ("Non-oracle MCTS, {sims} sims, the cell's trained network as prior and greedy "
                "rollouts, unseen items drawn from {items} (rlpack)")
HALVING_LABEL = ("Non-oracle MCTS with sequential halving at the root (m={m}, q_scale {q:g}), "
                 "{sims} sims, the cell's trained network as prior and greedy rollouts, unseen "
                 "items drawn from {items} (rlpack)")
#: the halving search of the tables: chosen on 60 generated CUT-2 sequences (seed 424242;
#: docs/studies/search_sweep.json), never on a test file
HALVING = {"root_selection": "halving", "considered_actions": 4, "q_scale": 100.0}
#: cells whose own sweep (``recipes/search_sweep.py``, 60 generated sequences of the cell's
#: data set, seed 424242; docs/studies/search_sweep.json) chose another halving setting
HALVING_BY_CELL: dict[str, dict] = {
    "rs_k0_b1": {"q_scale": 300.0},  # +2.58 ± 1.33 vs q_scale 100's +0.70 ± 1.19, m=8's -0.09
    "cut1_k1_b1": {"q_scale": 300.0},  # +2.39 ± 1.62 vs q_scale 100's +1.55 ± 1.51, m=8's +0.26
}
#: root selection -> (study key, row label prefix)
SEARCHES = {"puct": ("search", "Non-oracle MCTS,"),
            "halving": ("search_halving", "Non-oracle MCTS with sequential halving")}
#: leaf evaluation -> (study key suffix, row label prefix per root selection): the paper's
#: greedy rollouts, the cell's value network's estimate of the final utilisation
#: (``recipes/fit_value.py``, ``VALUE_DIR/CELL.pt``; no rollouts), or both, half and half
#: (AlphaGo's mixed leaves, ``LEAF_MIX``)
LEAVES = {"rollout": ("", {root: prefix for root, (_, prefix) in SEARCHES.items()}),
          "utilization": ("_value", {"puct": "Non-oracle MCTS with value leaves,",
                                     "halving": "Non-oracle MCTS with value leaves and sequential halving"}),
          "mixed": ("_mixed", {"puct": "Non-oracle MCTS with mixed leaves,",
                               "halving": "Non-oracle MCTS with mixed leaves and sequential halving"})}
#: the rollout's weight in a mixed leaf: Silver et al. 2016's lambda, fixed at their 0.5 (not tuned here)
LEAF_MIX = 0.5
VALUE_DIR = pathlib.Path("docs/results/networks/values")  # a cell's value file: VALUE_DIR/CELL.pt
VALUE_LABEL = ("Non-oracle MCTS with value leaves, {sims} sims, the cell's trained network as prior, "
               "leaves scored by its value network's final utilisation, unseen items drawn from "
               "{items} (rlpack)")
MIXED_LABEL = ("Non-oracle MCTS with mixed leaves, {sims} sims, the cell's trained network as prior, "
               "leaves scored half by its value network's final utilisation and half by a greedy "
               "rollout, unseen items drawn from {items} (rlpack)")
MIXED_HALVING_LABEL = ("Non-oracle MCTS with mixed leaves and sequential halving at the root (m={m}, "
                       "q_scale {q:g}), {sims} sims, the cell's trained network as prior, leaves "
                       "scored half by its value network's final utilisation and half by a greedy "
                       "rollout, unseen items drawn from {items} (rlpack)")
VALUE_HALVING_LABEL = ("Non-oracle MCTS with value leaves and sequential halving at the root (m={m}, "
                       "q_scale {q:g}), {sims} sims, the cell's trained network as prior, leaves "
                       "scored by its value network's final utilisation, unseen items drawn from "
                       "{items} (rlpack)")
#: item model -> the words of its row labels; each (root selection, item model) has its own row
ITEM_MODELS = {"training": "the data set's training frequencies", "uniform": "uniform types",
               "tails": "the tails of the data set's training sequences"}
#: fields a resume may change that still decide what a run makes (which weights it exports,
#: the RL step it takes): kept in its command
KEPT_IN_COMMAND = frozenset({"rl_average", "rl_lr", "rl_lr_step", "rl_lr_gamma"})
ITEM_SEQUENCES = 1000  # generated training sequences (seed 0) the item models are made of


def search_setting(root_selection: str, cell: str) -> dict:
    """The MCTS arguments of a cell's search row: none for PUCT (the paper's), else
    :data:`HALVING` with the cell's own choice (:data:`HALVING_BY_CELL`) on top.

    Examples:
        >>> search_setting("puct", "cut2_k0_b1")
        {}
        >>> search_setting("halving", "cut2_k0_b1")["considered_actions"]
        4
    """
    if root_selection == "puct":
        return {}
    if root_selection != "halving":
        raise ValueError(f"root_selection is one of {list(SEARCHES)}, got {root_selection!r}")
    return {**HALVING, **HALVING_BY_CELL.get(cell, {})}


def search_kinds() -> list[tuple[str, str, str]]:
    """Every search row kind: (study key, label prefix, label suffix). The tables' item
    model ("training") keeps the root selection's own key; others add theirs.

    Examples:
        >>> search_kinds()[0][0], search_kinds()[1][0]
        ('search', 'search_uniform')
        >>> [kind[:2] for kind in search_kinds() if kind[0] == "search_halving_value"]
        [('search_halving_value', 'Non-oracle MCTS with value leaves and sequential halving')]
    """
    return [(search_key(root, items, leaf), prefixes[root], f"unseen items drawn from {words} (rlpack)")
            for leaf, (_, prefixes) in LEAVES.items() for root in SEARCHES
            for items, words in ITEM_MODELS.items()]


def search_key(root_selection: str, items: str, leaf_eval: str = "rollout") -> str:
    """The study key of a search of ``root_selection`` and ``leaf_eval`` drawing unseen
    items from ``items``."""
    key = SEARCHES[root_selection][0] + LEAVES[leaf_eval][0]
    return key if items == "training" else f"{key}_{items}"


def value_file(cell: Cell, network_path: pathlib.Path) -> pathlib.Path:
    """The cell's value file, checked to be fitted to the play of ``network_path``.

    Raises:
        FileNotFoundError: there is none.
        ValueError: it was fitted from another network (the cell's was replaced since).
    """
    path = VALUE_DIR / f"{cell.name}.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{cell.name} has no value file at {str(path)!r}: "
                                f"python recipes/fit_value.py --cell {cell.name}")
    fitted = load_checkpoint(path).get("fitted_from_sha256")
    if fitted != file_digest(network_path):
        raise ValueError(f"{str(path)!r} was fitted to another network than {str(network_path)!r}; "
                         f"fit it again: python recipes/fit_value.py --cell {cell.name}")
    return path


def _cell_stats(result) -> dict:
    s = result.summary()
    return {"packed_items": s["mean"]["packed_items"], "utilization": s["mean"]["utilization"],
            "stderr_utilization": s["stderr"]["utilization"], "episodes": s["episodes"],
            "wall_time_s": result.wall_time}


def training_summary(cell: Cell, network_path: pathlib.Path, runs: pathlib.Path) -> dict:
    """Stages, frames (from the network file's own config), the command that made it and,
    when its run dir (``runs / NAME``, NAME from the config's ``run_dir``) holds the
    run's logs, its minutes, RL updates, supervised agreement and held-out curve, counted
    up to the network's own frames (a ``network_best.pt`` snapshot of a run that went on
    is not credited with the updates after it). Without the logs, the minutes are the
    file's own ``train_seconds`` (written by ``rlpack.training.train``) when it has them."""
    network = load_checkpoint(network_path)
    summary = record_summary(cell, network)
    cfg = network.get("config", {})
    run_dir = runs / pathlib.Path(cfg.get("run_dir") or cell.name).name
    if not _has(run_dir, "time/iteration_s"):  # the logs are gone: the file's own record
        return summary
    summary.pop("minutes_from", None)
    frames = summary["frames"]

    def upto(metric: str) -> list[tuple[int, float]]:  # the points the network had seen
        return [(step, value) for step, value in zip(*read_metric(run_dir, metric))
                if frames is None or step <= frames]

    summary["minutes"] = round(sum(v for _, v in upto("time/iteration_s")) / 60, 1)
    for key, metric, kind in (("rl_updates", "rl/iterations", int),
                              ("pretrain_accuracy", "pretrain/accuracy", float)):
        points = upto(metric) if _has(run_dir, metric) else []
        if points:
            summary[key] = kind(points[-1][1])
    if _has(run_dir, "eval/utilization"):
        summary["held_out_curve"] = [list(p) for p in upto("eval/utilization")]
    return summary


def record_summary(cell: Cell, record: dict) -> dict:
    """:func:`training_summary`'s fields from a network file's own record alone (its
    config, frames, ``train_seconds``, the ``command`` that wrote it when it was not
    ``train.py``), and its start's record as ``earlier`` when the
    run began from another network (``rlpack.algorithms.common.network_record``)."""
    cfg = record.get("config", {})
    summary = {"frames": record.get("frames"), "search_updates": record.get("updates"),
               "run_dir": cfg.get("run_dir"), "pretrain_teacher": cfg.get("pretrain_teacher"),
               "init_network": cfg.get("init_network"), "rl_stage": cfg.get("rl_iterations", 0) > 0,
               "precision": cfg.get("precision") or "float32",
               "command": record.get("command") or _command(cell, cfg),
               "search_oracle": bool(cfg.get("oracle")), "item_model": cfg.get("item_model"),
               "net": net_size(record), "reads": net_reads(record)}
    if record.get("train_seconds") is not None:
        summary["minutes"] = round(float(record["train_seconds"]) / 60, 1)
        summary["minutes_from"] = "network file"
    if record.get("earlier"):
        summary["earlier"] = record_summary(cell, record["earlier"])
    return summary


def net_size(record: dict) -> str:
    """``"WIDTHxDEPTH"`` of a network file's net (its ``network`` entry, else its config).

    Examples:
        >>> net_size({"network": {"net_config": {"width": 128, "depth": 6}}})
        '128x6'
    """
    net = _net_config(record)
    return f"{net['width']}x{net['depth']}"


def net_reads(record: dict) -> str:
    """What a network file's net reads beyond the observation (a row label's words), or "".

    Examples:
        >>> net_reads({"network": {"net_config": {"width": 64, "depth": 6}}})
        ''
        >>> net_reads({"network": {"net_config": {"score_planes": "best", "score_prior": 16.0}}})
        " reading best's ranking (16 x it on the logits)"
    """
    net = _net_config(record)
    if not net.get("score_planes"):
        return ""
    prior = net.get("score_prior") or 0.0
    return f" reading {net['score_planes']}'s ranking" + (f" ({prior:g} x it on the logits)" if prior else "")


def _net_config(record: dict) -> dict:
    net = (record.get("network") or {}).get("net_config")
    if net is None:
        default, cfg = AlphaBPPConfig(), record.get("config", {})
        net = {"width": cfg.get("net_width", default.net_width),
               "depth": cfg.get("net_depth", default.net_depth),
               "score_planes": cfg.get("net_score_planes", ""),
               "score_prior": cfg.get("net_score_prior", 0.0)}
    return net


def _command(cell: Cell, cfg: dict) -> str:
    """The train.py command: the cell's config file plus the flags this run changed."""
    base = {**dataclasses.asdict(AlphaBPPConfig()), **cell_config(cell.name)}
    flags = []
    for key, value in cfg.items():
        if key in MAY_CHANGE_ON_RESUME - KEPT_IN_COMMAND or key not in base or base[key] == value or (
                isinstance(value, list) and tuple(value) == tuple(base[key])):
            continue
        flag = "--" + key.replace("_", "-")
        flags.append(f"{flag} {' '.join(map(str, value))}" if isinstance(value, list)
                     else (flag if value is True else f"--no-{flag[2:]}" if value is False
                           else f"{flag} {shlex.quote(str(value))}"))
    return " ".join([f"python recipes/train.py --algo alphabpp --config "
                     f"recipes/configs/cells/{cell.name}.yaml", *flags,
                     f"--run-dir {cfg.get('run_dir') or 'runs/' + cell.name}"])


def _has(run_dir: pathlib.Path, metric: str) -> bool:
    return any(run_dir.glob(f"csv/*/scalars/{metric}.csv"))


def stages_label(summary: dict) -> str:
    """Which stages ran: "supervised + self-critical RL", "... + search loop" (a run that
    continued another counts the earlier run's stages too)."""
    earlier = summary.get("earlier") or {}
    parts = [name for name, ran in (
        ("supervised", summary.get("pretrain_teacher") or summary.get("init_network")),
        ("self-critical RL", summary.get("rl_stage") or earlier.get("rl_stage")),
        (_search_loop(summary), summary.get("search_updates"))) if ran]
    return " + ".join(parts) or "stages unknown"


def _search_loop(summary: dict) -> str:
    if summary.get("search_oracle"):
        return "search loop (oracle search)"
    items = ITEM_MODELS.get(summary.get("item_model") or "", "")
    return f"search loop (non-oracle search, unseen items from {items})" if items else "search loop"


def network_label(summary: dict) -> str:
    """The row's method name; "AlphaBPP" only when the last stage was the search loop."""
    label = ALPHABPP_LABEL if summary.get("search_updates") else NETWORK_LABEL
    return label.format(stages=stages_label(summary), net=summary.get("net", "64x6"),
                        reads=summary.get("reads", ""))


def _drop_cell(rows: list[dict], prefix: str, cell: Cell, committed_only: bool = False,
               suffix: str = "") -> list[dict]:
    """``rows`` without ``cell``'s entry in rows whose method starts with ``prefix`` and
    ends with ``suffix`` (a relabelled cell moves to its new row); rows left empty go.
    ``committed_only`` keeps the entries of other network files (made with ``--network``)."""
    for row in rows:
        if row["method"].startswith(prefix) and row["method"].endswith(suffix) and (
                row["rotations"], row["buffer_size"]) == (cell.rotations, cell.buffer_size):
            if committed_only and "--network" in row.get("commands", {}).get(cell.data, ""):
                continue
            row["cells"].pop(cell.data, None)
            row.get("commands", {}).pop(cell.data, None)
    return [row for row in rows if row["cells"]]


def _merge_row(rows: list[dict], method: str, cell: Cell, stats: dict, command: str) -> None:
    for row in rows:
        if (row["method"], row["rotations"], row["buffer_size"]) == (
                method, cell.rotations, cell.buffer_size):
            break
    else:
        row = {"method": method, "source": "measured (rlpack)", "rotations": cell.rotations,
               "buffer_size": cell.buffer_size, "rules": "paper", "oracle": False, "cells": {},
               "protocol": "Zhao test files, sequences 1..100", "commands": {}}
        rows.append(row)
    row["cells"][cell.data] = stats
    row.setdefault("commands", {})[cell.data] = command


def item_model(cell: Cell, kind: str) -> ItemModel | None:
    """What the non-oracle search draws unseen items from (a key of :data:`ITEM_MODELS`):
    the item frequencies of the cell's generator (its training distribution, never the
    test files), the tails of its sequences from the volume seen (:class:`SequenceTails`),
    or the planner's default, uniform over the size range (None)."""
    if kind not in ITEM_MODELS:
        raise ValueError(f"item model is one of {list(ITEM_MODELS)}, got {kind!r}")
    if kind == "uniform":
        return None
    sequences = make_sequences(cell.data, ITEM_SEQUENCES, seed=0)
    if kind == "tails":
        return SequenceTails(sequences, name=f"{cell.data} training sequences")
    return ItemModel.empirical(sequences, name=f"{cell.data} training frequencies")


def cell_env(cell: Cell) -> dict:
    """The env settings of ``cell`` (10x10x10, "paper" rules) as ``evaluate`` keywords."""
    return dict(bin_size=(10, 10, 10), buffer_size=cell.buffer_size, rotations=cell.rotations,
                rules="paper")


def search_kwargs(cell: Cell, network_path: pathlib.Path, simulations: int, items: ItemModel | None,
                  **overrides) -> dict:
    """The non-oracle search of the tables: the network as prior and greedy rollouts (bf16
    where this CPU runs it fast, else float32: emulated bf16 is ~20x slower), unseen items
    from ``items``; ``overrides`` are further :class:`MCTS` arguments."""
    return {"checkpoint": str(network_path), "simulations": simulations, "rollout_policy": "prior",
            "rollout_temperature": 0.0, "network_dtype": resolve_precision("auto"), "oracle": False,
            "item_model": items, **overrides}


def score_cell(cell: Cell, simulations: int, runs: pathlib.Path,
               network_path: pathlib.Path | None = None,
               items: str = "training", root_selection: str = "puct", workers: int = 1,
               leaf_eval: str = "rollout", search_further: bool = False,
               reuse_test: bool = False) -> dict:
    """Network alone (test + further, paired with ``best`` and, when it continued from
    another network, with that one) and, optionally, under search (``root_selection``:
    a key of :data:`SEARCHES`, ``leaf_eval`` one of :data:`LEAVES`; its sequences split
    across ``workers`` Ray processes, :func:`rlpack.distributed.evaluate_split`, when more
    than one) on the test sequences and, with ``search_further``, on the further ones too
    (the tables' row stays the test one; the further figures go to the study file).
    ``reuse_test`` takes the test sequences' search from the study file instead of running
    it again (:func:`reused_search`), so ``search_further`` after a row costs only the
    further sequences."""
    network_path = network_path or cell.network_path
    env = cell_env(cell)
    net = {"checkpoint": str(network_path)}
    training = training_summary(cell, network_path, runs)
    digest = file_digest(network_path)
    previous = _study().get("cells", {}).get(cell.name, {})
    start = pathlib.Path(training.get("init_network") or "")
    training = carried_training(training, previous, digest,
                                _file_digest_or(start) if training.get("init_network") else None)
    out: dict = {"cell": cell.name, "network": str(network_path), "network_sha256": digest,
                 "training": training, "committed": network_path == cell.network_path}
    alones = {}  # part -> (the network alone, its sequences)
    for part, (first, num) in (("test", TEST), ("further", FURTHER)):
        data = load_dataset(f"zhao:{cell.data}", first, num)
        alone = evaluate("network", data, policy_kwargs=net, **env)
        best = evaluate("best", data, **env)
        out[part] = {"sequences": f"zhao:{cell.data} {first}..{first + num - 1}",
                     "network": _cell_stats(alone), "best": _cell_stats(best),
                     "network_minus_best": paired_difference(alone, best)}
        line = (f"{cell.name} {part:>7}: network {alone.summary()['mean']['utilization']:.4f} "
                f"best {best.summary()['mean']['utilization']:.4f} paired "
                f"{out[part]['network_minus_best']['mean'] * 100:+.2f} "
                f"± {out[part]['network_minus_best']['stderr'] * 100:.2f}")
        if start.is_file():
            before = evaluate("network", data, policy_kwargs={"checkpoint": str(start)}, **env)
            out[part]["start"] = _cell_stats(before)
            out[part]["network_minus_start"] = paired_difference(alone, before)
            line += f"; vs its start {out[part]['network_minus_start']['mean'] * 100:+.2f}"
        alones[part] = (alone, data)
        print(line, flush=True)
    if simulations:
        key = search_key(root_selection, items, leaf_eval)
        setting = search_setting(root_selection, cell.name)
        leaves = {}
        if leaf_eval in VALUE_FILE_LEAVES:
            values = value_file(cell, network_path)
            leaves = {"leaf_eval": leaf_eval, "value_checkpoint": str(values),
                      **({"leaf_mix": LEAF_MIX} if leaf_eval == "mixed" else {})}
        kwargs = search_kwargs(cell, network_path, simulations, item_model(cell, items), **setting,
                               **leaves)
        described = {"simulations": simulations, "oracle": False, "item_model": items,
                     "setting": setting}
        if leaves:
            described.update(leaf_eval=leaf_eval, value_network=str(values),
                             value_sha256=file_digest(values),
                             **{k: v for k, v in leaves.items() if k == "leaf_mix"})
        if reuse_test:
            out[key] = reused_search(previous, key, digest, described)
            out["reused"] = [key]  # record() keeps that row and its command as they are
            print(f"{cell.name}  search ({root_selection}): reusing the study file's "
                  f"{out[key]['result']['utilization']:.4f}", flush=True)
        else:
            test_alone, test_data = alones["test"]
            search = evaluate_split("mcts", test_data, workers, policy_kwargs=kwargs, **env)
            out[key] = {**described, "result": _cell_stats(search),
                        "search_minus_network": paired_difference(search, test_alone)}
            print(f"{cell.name}  search ({root_selection}): "
                  f"{search.summary()['mean']['utilization']:.4f} paired vs network "
                  f"{out[key]['search_minus_network']['mean'] * 100:+.2f}", flush=True)
        if search_further:
            further_alone, further_data = alones["further"]
            further = evaluate_split("mcts", further_data, workers, policy_kwargs=kwargs, **env)
            out[key]["further"] = {"sequences": out["further"]["sequences"],
                                   "result": _cell_stats(further),
                                   "search_minus_network": paired_difference(further, further_alone)}
            d = out[key]["further"]["search_minus_network"]
            print(f"{cell.name}  search ({root_selection}) on {out['further']['sequences']}: "
                  f"{further.summary()['mean']['utilization']:.4f} paired vs network "
                  f"{d['mean'] * 100:+.2f} ± {d['stderr'] * 100:.2f}", flush=True)
    return out


def reused_search(previous: dict, key: str, digest: str, described: dict) -> dict:
    """The test sequences' figures of the search ``key`` from the study file's entry
    ``previous`` of the cell, checked to be the same search of the same network (the planner
    is seeded: running it again gives the same figures).

    Raises:
        ValueError: the entry has no such search, or it was of another network, value file,
            budget or setting (named).
    """
    earlier = previous.get(key)
    if earlier is None or previous.get("network_sha256") != digest:
        raise ValueError(f"the study file has no {key!r} search of this network to reuse; "
                         f"run it without --reuse-test")
    differ = sorted(name for name, value in described.items()
                    if name != "value_network" and earlier.get(name) != value)
    if differ:
        raise ValueError(f"the study file's {key!r} search differs in {', '.join(differ)}; "
                         f"run it without --reuse-test")
    return {name: value for name, value in earlier.items() if name != "further"}


def carried_training(training: dict, previous: dict, digest: str, start_digest: str | None) -> dict:
    """The training summary to record: ``training`` (just read from the network file and
    its run's logs) with what the cell's previous record (``previous``) knew that they no
    longer tell. The same network (``digest``) with its run's logs gone: the previous
    summary whole; the same network: the previous ``earlier`` (read from the earlier runs'
    logs while they were there; the file's own record has fewer fields); a network
    continued from the one scored before (``start_digest``): that one's summary as
    ``earlier``.

    Examples:
        >>> old = {"network_sha256": "a", "training": {"minutes": 5, "earlier": {"rl_updates": 9}}}
        >>> carried_training({"minutes": 7, "earlier": {"minutes_from": "network file"}}, old, "a", None)
        {'minutes': 7, 'earlier': {'rl_updates': 9}}
        >>> carried_training({"minutes": 3, "init_network": "s.pt"}, old, "b", "a")["earlier"]["minutes"]
        5
    """
    same = previous.get("network_sha256") == digest
    if same and ("minutes" not in training or "minutes_from" in training):
        return previous["training"]
    if same and "earlier" in previous.get("training", {}):
        return {**training, "earlier": previous["training"]["earlier"]}
    if start_digest is not None and previous.get("network_sha256") == start_digest:
        return {**training, "earlier": previous["training"]}
    return training


def _study() -> dict:
    return json.loads(STUDY.read_text()) if STUDY.exists() else {"cells": {}}


def _file_digest_or(path: pathlib.Path) -> str | None:
    return file_digest(path) if path.is_file() else None


def file_digest(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def record(out: dict, command: str) -> None:
    """Merge one cell's figures into the rows and study files (under a lock, so several
    processes may score cells side by side)."""
    cell = CELLS[out["cell"]]
    reused = out.pop("reused", [])  # test figures taken from the study file: row stands
    fresh = [k for k, _, _ in search_kinds() if k in out and k not in reused]  # searched now
    with locked(ROWS):
        rows_file = json.loads(ROWS.read_text()) if ROWS.exists() else {
            "title": "rlpack trained networks per cell (measured)", "description": DESCRIPTION,
            "rows": []}
        study = _study()
        key = cell.name if out["committed"] else f"{cell.name} ({out['network']})"
        previous = study["cells"].get(key, {})
        for kind, prefix, suffix in search_kinds():
            if kind in out:
                continue
            if previous.get("network_sha256") == out["network_sha256"] and kind in previous:
                out[kind] = previous[kind]  # same network: its search figures stand
            elif out["committed"]:  # another network: its old search row no longer describes it
                rows_file["rows"] = _drop_cell(rows_file["rows"], prefix, cell, suffix=suffix)
        study["cells"][key] = out
        label = network_label(out["training"])
        # the committed network has one row per cell; another file (--network) one per label
        for prefix in (("Trained network alone", "AlphaBPP network") if out["committed"]
                       else (label,)):
            rows_file["rows"] = _drop_cell(rows_file["rows"], prefix, cell, out["committed"])
        _merge_row(rows_file["rows"], label, cell,
                   {**out["test"]["network"], "paired": out["test"]["network_minus_best"]}, command)
        for kind, prefix, suffix in search_kinds():
            if kind not in fresh:  # a search row kept from before keeps its command
                continue
            search = out[kind]
            rows_file["rows"] = _drop_cell(rows_file["rows"], prefix, cell, suffix=suffix)
            _merge_row(rows_file["rows"], search_label(search), cell,
                       {**search["result"], "paired": search["search_minus_network"]}, command)
        study["versions"] = versions()
        write_json(STUDY, study)
        write_json(ROWS, rows_file)


def search_label(search: dict) -> str:
    """A search row's name: PUCT (the paper's) or halving at the root, with its settings."""
    items = ITEM_MODELS[search.get("item_model", "uniform")]
    setting = search.get("setting") or {}
    if search.get("leaf_eval") in VALUE_FILE_LEAVES:
        value = search["leaf_eval"] == "utilization"
        if setting.get("root_selection") == "halving":
            label = VALUE_HALVING_LABEL if value else MIXED_HALVING_LABEL
            return label.format(m=setting["considered_actions"], q=setting["q_scale"],
                                sims=search["simulations"], items=items)
        return (VALUE_LABEL if value else MIXED_LABEL).format(sims=search["simulations"], items=items)
    if setting.get("root_selection") == "halving":
        return HALVING_LABEL.format(m=setting["considered_actions"], q=setting["q_scale"],
                                    sims=search["simulations"], items=items)
    return SEARCH_LABEL.format(sims=search["simulations"], items=items)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
    p.add_argument("--simulations", type=int, default=0, help="also the non-oracle search (0: no)")
    p.add_argument("--runs", type=pathlib.Path, default=pathlib.Path("runs"),
                   help="where the cells' run dirs are (training summaries)")
    p.add_argument("--item-model", choices=list(ITEM_MODELS), default="training",
                   help="the search's unseen items: the generator's training frequencies, the "
                        "tails of its training sequences, or uniform")
    p.add_argument("--root-selection", choices=list(SEARCHES), default="puct",
                   help="the search's root: PUCT (the paper's) or sequential halving (search_setting)")
    p.add_argument("--leaf-eval", choices=list(LEAVES), default="rollout",
                   help="the search's leaves: greedy rollouts (the paper's), the cell's value "
                        "network (VALUE_DIR/CELL.pt, recipes/fit_value.py), or both mixed (LEAF_MIX)")
    p.add_argument("--network", type=pathlib.Path, default=None,
                   help="score this network file in the cell's place (one --cells only)")
    p.add_argument("--search-further", action="store_true",
                   help="also run the search on the further sequences (FURTHER), paired with the "
                        "network there (study file only; the tables' row is the test sequences')")
    p.add_argument("--reuse-test", action="store_true",
                   help="with --search-further: take the test sequences' search from the study "
                        "file (the same network, value file, budget and setting) and run only "
                        "the further sequences")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workers", type=int, default=1,
                   help="split the search's sequences across N Ray processes, one thread each")
    args = p.parse_args(argv)
    if args.network is not None and len(args.cells) != 1:
        p.error("--network scores one cell: name it with --cells")
    if args.network is not None and args.simulations:
        p.error("--simulations scores the cell's committed network; drop --network")
    if args.search_further and not args.simulations:
        p.error("--search-further needs --simulations")
    if args.reuse_test and not args.search_further:
        p.error("--reuse-test needs --search-further")
    if args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    if args.network is not None and not args.network.is_file():
        p.error(f"--network {args.network}: no such file")
    set_threads(args.threads)
    command = "python recipes/cell_results.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    for name in args.cells:
        record(score_cell(CELLS[name], args.simulations, args.runs, args.network,
                          args.item_model, args.root_selection, args.workers, args.leaf_eval,
                          args.search_further, args.reuse_test),
               command)
    print(f"wrote {ROWS} and {STUDY}; now: python recipes/results_table.py --render-only")


if __name__ == "__main__":
    main()
