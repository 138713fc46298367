"""Batched evaluation of a packing policy: numbers, placement plans (JSON Lines) and their replay check.

All sequences of a data set run in one :class:`rlpack.envs.PackingEnv` (one batch
row each) and the loop ``policy -> env.step -> step_mdp`` goes on until every row
is done. Every placement is read back from the env's ``placed_item`` /
``placed_size`` / ``placed_position`` keys and written as one JSON line per
episode, in this schema (what a robot cell consumes)::

    {"dataset": str, "sequence_index": int, "bin": [W, L, H], "buffer_size": b,
     "rotations": k, "rules": "paper" | "zhao2021" | ...,
     "items": [[w, l, h], ...],          # the whole sequence, arrival order, as given
     "placements": [{"item": i,           # index into "items"
                     "size": [w, l, h],   # as placed (after rotation)
                     "position": [x, y, z]}, ...],   # front-left-bottom corner
     "packed_items": int, "utilization": float}       # utilization in [0, 1]

:func:`replay_episode` re-places every placement of a line on a fresh height map,
checking it against the rules, and returns the counts it finds.

Examples:
    >>> data = load_dataset("cut2", first=0, num=4)
    >>> result = evaluate("first-fit", data, buffer_size=3)
    >>> result.packed_items.shape
    torch.Size([4])
    >>> replay_episode(result.episodes[0])["packed_items"] == result.episodes[0]["packed_items"]
    True
"""

from __future__ import annotations

import datetime
import json
import math
import os
import pathlib
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor
from torchrl.envs.utils import step_mdp

from rlpack.atomic import write_text
from rlpack.data import GENERATORS, find_zhao, load_sequences, make_sequences, pad_sequences
from rlpack.envs import PackingEnv, core
from rlpack.envs.rules import get_rule, rule_name

__all__ = [
    "Dataset",
    "EvaluationResult",
    "evaluate",
    "paired_difference",
    "load_dataset",
    "read_jsonl",
    "replay_episode",
    "set_threads",
    "versions",
    "write_json",
    "write_jsonl",
]

PathLike = str | os.PathLike


# ------------------------------------------------------------------------------ data
@dataclass
class Dataset:
    """Sequences to evaluate on, with where they came from.

    Attributes:
        name: short name written into every JSON line (``"cut_1.pt"``, ``"cut2"``, ...).
        indices: the index of each sequence in its file or generator stream.
        sequences: ``LongTensor[T_i, 3]`` each, in arrival order.
        source: the ``data`` argument it was loaded from (a path or a generator name).
        seed: the generator seed (None for files).
    """

    name: str
    indices: list[int]
    sequences: list[Tensor]
    source: str
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.sequences)


def load_dataset(data: str | PathLike, first: int = 1, num: int = 100, *, seed: int = 0,
                 bin_size: Sequence[int] = (10, 10, 10)) -> Dataset:
    """Sequences ``first .. first + num - 1`` of a file or a generator.

    Args:
        data: a generator name (``"rs"``, ``"cut1"``, ``"cut2"``), ``"zhao:<name>"`` for a
            Zhao et al. 2021 test file (:func:`rlpack.data.zhao_path`), or a path to a
            Zhao ``.pt`` or JSON sequence file.
        first: index of the first sequence (the paper's protocol starts at 1, as
            upstream's test script skips index 0).
        num: how many sequences.
        seed: generator seed (generators only).
        bin_size: ``(W, L, H)``; file items are checked to fit it.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: corrupt file, unknown name, or ``first``/``num`` out of the file's range.

    Examples:
        >>> d = load_dataset("rs", first=1, num=2, seed=3)
        >>> d.name, d.indices
        ('rs', [1, 2])
    """
    if first < 0 or num < 1:
        raise ValueError(f"need first >= 0 and num >= 1, got first={first}, num={num}")
    data = os.fspath(data)
    if data in GENERATORS:
        seqs = make_sequences(data, num, first=first, seed=seed, bin_size=bin_size)
        return Dataset(data, list(range(first, first + num)), seqs, data, seed)
    path = find_zhao(data.split(":", 1)[1]) if data.startswith("zhao:") else pathlib.Path(data)
    if not path.exists():
        raise FileNotFoundError(
            f"data {data!r}: no such file {path} (give a .pt/.json sequence file, "
            f"'zhao:cut1|cut2|rs', or a generator name {sorted(GENERATORS)})")
    seqs = load_sequences(path, bin_size=bin_size)
    if first + num > len(seqs):
        raise ValueError(f"{path}: holds {len(seqs)} sequences, cannot take {num} from index {first}")
    return Dataset(path.name, list(range(first, first + num)), seqs[first:first + num], str(path))


# ------------------------------------------------------------------------ evaluation
@dataclass
class EvaluationResult:
    """What :func:`evaluate` measured on one data set.

    Attributes:
        config: the settings (data set, bin, b, k, rules, policy name).
        sequence_index: ``[S]`` index of each sequence.
        packed_items: ``[S]`` items placed per episode.
        utilization: ``[S]`` packed volume / bin volume, in [0, 1].
        episodes: one JSON-ready placement record per episode (the module's schema).
        wall_time: seconds the rollout took.
        oracle: whether the policy read hidden state (the future items).
    """

    config: dict
    sequence_index: Tensor
    packed_items: Tensor
    utilization: Tensor
    episodes: list[dict]
    wall_time: float
    oracle: bool = False
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Means and standard errors of the mean of both metrics."""
        out: dict = {"episodes": len(self.packed_items), "mean": {}, "stderr": {}}
        for key, value in (("packed_items", self.packed_items.double()),
                           ("utilization", self.utilization.double())):
            out["mean"][key] = float(value.mean())
            n = len(value)
            out["stderr"][key] = float(value.std() / math.sqrt(n)) if n > 1 else 0.0
        return out

    def to_json(self) -> dict:
        """The JSON-ready cell: config, per-sequence numbers, means, standard errors, time."""
        per_sequence = [
            {"sequence_index": int(i), "packed_items": int(n), "utilization": float(u)}
            for i, n, u in zip(self.sequence_index, self.packed_items, self.utilization)
        ]
        return {**self.config, "oracle": self.oracle, **self.summary(),
                "wall_time_s": self.wall_time, "per_sequence": per_sequence, **self.extra}


def _build_policy(policy, env: PackingEnv, policy_kwargs: dict | None):
    if isinstance(policy, str):
        from rlpack.policies import make_policy  # the registry imports heuristics lazily here

        return make_policy(policy, env, **(policy_kwargs or {}))
    if policy_kwargs:
        raise ValueError("policy_kwargs only apply when the policy is given by name")
    return policy


def evaluate(policy, dataset: Dataset, *, bin_size: Sequence[int] = (10, 10, 10),
             buffer_size: int = 1, rotations: int = 0, rules: str = "paper", lookahead: int = 0,
             policy_kwargs: dict | None = None, backend: str = "auto", device: str = "cpu",
             progress: bool = False) -> EvaluationResult:
    """Run a policy on every sequence of ``dataset`` in one batched env until all are done.

    Args:
        policy: a policy name for :func:`rlpack.policies.make_policy`, or a module that
            reads the env's TensorDict and writes ``action``.
        dataset: from :func:`load_dataset`.
        bin_size, buffer_size, rotations, rules, lookahead, backend, device: the env's
            settings (see :class:`rlpack.envs.PackingEnv`).
        policy_kwargs: builder arguments when ``policy`` is a name.
        progress: show a tqdm bar of finished episodes.

    Returns:
        :class:`EvaluationResult` with the per-episode numbers and placement records.

    Examples:
        >>> r = evaluate("first-fit", load_dataset("cut1", num=3))
        >>> 0 < r.summary()["mean"]["utilization"] <= 1
        True
    """
    bin_size = tuple(int(s) for s in bin_size)
    S = len(dataset)
    start = time.perf_counter()
    env = PackingEnv(batch_size=S, bin_size=bin_size, buffer_size=buffer_size, rotations=rotations,
                     lookahead=lookahead, rules=rules, sequences=pad_sequences(dataset.sequences),
                     backend=backend, device=device)
    module = _build_policy(policy, env, policy_kwargs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=S, desc=f"{_policy_name(policy)} on {dataset.name}", unit="episode",
                   leave=False)
    items, sizes, positions, placed = [], [], [], []
    with torch.no_grad():
        td = env.reset()
        done = td.get("done").reshape(-1)
        while not bool(done.all()):
            td = module(td)
            td = env.step(td)
            nxt = td.get("next")
            placed.append(nxt.get("packed_items") > td.get("packed_items"))
            items.append(nxt.get("placed_item"))
            sizes.append(nxt.get("placed_size"))
            positions.append(nxt.get("placed_position"))
            td = step_mdp(td)
            now_done = td.get("done").reshape(-1)
            if bar is not None:
                bar.update(int(now_done.sum() - done.sum()))
            done = now_done
    if bar is not None:
        bar.close()
    packed_items = td.get("packed_items").cpu()
    utilization = td.get("packed_volume").cpu().double() / math.prod(bin_size)
    wall = time.perf_counter() - start

    config = {"policy": _policy_name(policy), "dataset": dataset.name, "data": dataset.source,
              "first": dataset.indices[0] if dataset.indices else None, "num": S,
              "seed": dataset.seed, "bin": list(bin_size), "buffer_size": int(buffer_size),
              "rotations": int(rotations), "lookahead": int(lookahead), "rules": rule_name(rules)}
    episodes = _episode_records(dataset, config, placed, items, sizes, positions,
                                packed_items, utilization)
    return EvaluationResult(config, torch.tensor(dataset.indices), packed_items, utilization,
                            episodes, wall, oracle=bool(getattr(module, "oracle", False)))


def paired_difference(a: EvaluationResult, b: EvaluationResult) -> dict[str, float]:
    """``a`` minus ``b`` on the same sequences: mean utilisation gap, its standard error, wins.

    Both policies met the same items, so the per-sequence difference removes the
    sequences' own difficulty: its standard error is the one to compare two policies by.

    Raises:
        ValueError: the two results are not on the same sequences.

    Examples:
        >>> d = load_dataset("cut1", num=4)
        >>> gap = paired_difference(evaluate("best", d), evaluate("first-fit", d))
        >>> sorted(gap)
        ['losses', 'mean', 'sequences', 'stderr', 'ties', 'wins']
    """
    same = (a.config.get("data"), a.config.get("seed")) == (b.config.get("data"), b.config.get("seed"))
    if not same or not torch.equal(a.sequence_index, b.sequence_index):
        raise ValueError(f"paired_difference needs results on the same sequences, got "
                         f"{a.config.get('data')} {a.sequence_index.tolist()[:3]}... and "
                         f"{b.config.get('data')} {b.sequence_index.tolist()[:3]}...")
    diff = a.utilization.double() - b.utilization.double()
    n = len(diff)
    return {"mean": float(diff.mean()), "stderr": float(diff.std() / math.sqrt(n)) if n > 1 else 0.0,
            "wins": int((diff > 0).sum()), "ties": int((diff == 0).sum()),
            "losses": int((diff < 0).sum()), "sequences": n}


def _policy_name(policy) -> str:
    if isinstance(policy, str):
        return policy
    return str(getattr(policy, "name", type(policy).__name__))


def _episode_records(dataset: Dataset, config: dict, placed, items, sizes, positions,
                     packed_items: Tensor, utilization: Tensor) -> list[dict]:
    """Turn the per-step ``[T, N]`` placement tensors into one JSON record per episode."""
    if placed:
        placed_t = torch.stack(placed, 1).cpu()  # [N, T]
        item_t = torch.stack(items, 1).cpu().tolist()
        size_t = torch.stack(sizes, 1).cpu().tolist()
        pos_t = torch.stack(positions, 1).cpu().tolist()
    records = []
    for n, (index, seq) in enumerate(zip(dataset.indices, dataset.sequences)):
        steps = placed_t[n].nonzero().squeeze(-1).tolist() if placed else []
        records.append({
            "dataset": dataset.name,
            "sequence_index": int(index),
            "bin": config["bin"],
            "buffer_size": config["buffer_size"],
            "rotations": config["rotations"],
            "rules": config["rules"],
            "items": seq.tolist(),
            "placements": [{"item": int(item_t[n][t]), "size": size_t[n][t],
                            "position": pos_t[n][t]} for t in steps],
            "packed_items": int(packed_items[n]),
            "utilization": float(utilization[n]),
        })
    return records


# ---------------------------------------------------------------------------- replay
def replay_episode(record: dict, rules: str | None = None, backend: str = "torch") -> dict:
    """Re-place every placement of a JSON-line record on a fresh height map, checking each.

    Checks, for every placement in order: the item is in the buffer at that moment
    (one of the first ``buffer_size`` items not yet placed, in arrival order), the size is
    one of its allowed orientations, the position is inside the bin, ``z`` is where the
    item comes to rest, it is under the ceiling and stable under the rule set.

    Args:
        record: one line of ``placements.jsonl`` (see the module docstring).
        rules: rule set to check against (default: the record's ``rules``).
        backend: placement-stats backend.

    Returns:
        ``{"packed_items": int, "utilization": float, "height_map": [[...]]}``.

    Raises:
        ValueError: naming the first placement that breaks a rule.

    Examples:
        >>> rec = {"bin": [4, 4, 4], "buffer_size": 1, "rotations": 0, "rules": "paper",
        ...        "items": [[2, 2, 2]], "placements": [{"item": 0, "size": [2, 2, 2],
        ...        "position": [0, 0, 0]}]}
        >>> replay_episode(rec)["utilization"]
        0.125
    """
    W, L, H = (int(v) for v in record["bin"])
    b, k = int(record["buffer_size"]), int(record["rotations"])
    rule = get_rule(rules or record["rules"])
    items = torch.tensor(record["items"], dtype=torch.long).reshape(-1, 3)
    hm = torch.zeros(1, W, L, dtype=torch.long)
    used = torch.zeros(len(items), dtype=torch.bool)
    volume = 0
    for t, p in enumerate(record["placements"]):
        where = f"placement {t} (sequence {record.get('sequence_index')})"
        i = int(p["item"])
        if not 0 <= i < len(items) or used[i]:
            raise ValueError(f"{where}: item {i} is not an unplaced item of the sequence")
        waiting = (~used).nonzero().squeeze(-1)[:b]
        if i not in waiting.tolist():
            raise ValueError(f"{where}: item {i} is not in the buffer (it holds {waiting.tolist()})")
        size = torch.tensor(p["size"], dtype=torch.long)
        if not (core.orient(items[i], k) == size).all(-1).any():
            raise ValueError(f"{where}: size {p['size']} is not an orientation of item "
                             f"{items[i].tolist()} with rotations={k}")
        x, y, z = (int(v) for v in p["position"])
        if not (0 <= x <= W - size[0] and 0 <= y <= L - size[1]):
            raise ValueError(f"{where}: position {p['position']} puts {p['size']} outside the bin")
        stats = core.placement_stats(hm, size[None, None], H, backend)
        rest = int(stats.rest_height[0, 0, x, y])
        if z != rest:
            raise ValueError(f"{where}: z={z} but the item rests at z={rest}")
        if not bool(stats.fits[0, 0, x, y]):
            raise ValueError(f"{where}: the item would stick out over the ceiling H={H}")
        area = size[0] * size[1]
        stable = rest == 0 or bool(rule(stats.supported[0, 0, x, y], area, stats.corners[0, 0, x, y]))
        if not stable:
            raise ValueError(f"{where}: not stable under rules {record['rules']!r}")
        hm, _ = core.place(hm, size[None], torch.tensor([x]), torch.tensor([y]))
        used[i] = True
        volume += int(size.prod())
    return {"packed_items": len(record["placements"]), "utilization": volume / (W * L * H),
            "height_map": hm[0].tolist()}


# ---------------------------------------------------------------------------- files
def write_json(path: PathLike, obj) -> None:
    """Write ``obj`` as indented JSON, atomically (temp file + ``os.replace``)."""
    write_text(path, json.dumps(obj, indent=2) + "\n")


def write_jsonl(path: PathLike, records: Sequence[dict]) -> None:
    """Write one compact JSON object per line, atomically.

    Examples:
        >>> write_jsonl("/tmp/x.jsonl", [{"a": 1}, {"a": 2}])
        >>> [r["a"] for r in read_jsonl("/tmp/x.jsonl")]
        [1, 2]
    """
    write_text(path, "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records))


def read_jsonl(path: PathLike) -> list[dict]:
    """Read a JSON Lines file (blank lines skipped); errors name the bad line."""
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if line.strip():
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError as error:
                    raise ValueError(f"{path}:{n}: not valid JSON ({error})") from None
    return out


def set_threads(threads: int) -> None:
    """Set torch's and numba's thread counts (for scripts; the evaluation tensors are small).

    Examples:
        >>> set_threads(1)
        >>> torch.get_num_threads()
        1
    """
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    try:
        import numba

        numba.set_num_threads(min(int(threads), numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover
        pass
    torch.set_num_threads(int(threads))  # after numba: its threading layer may reset OpenMP's


def versions() -> dict:
    """Versions of the packages the numbers depend on."""
    import numpy
    import tensordict
    import torchrl

    import rlpack

    return {"rlpack": rlpack.__version__, "torch": torch.__version__,
            "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "numpy": numpy.__version__, "python": platform.python_version(),
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
