"""Fill docs/results.md: measure policies on the seed paper's 9 cells and tabulate them beside the papers.

The protocol is the seed paper's: Zhao et al.'s test files CUT-1, CUT-2 and RS,
sequences 1..100, rule set "paper", 10x10x10 bin; settings (k=0, b=1), (k=1, b=1) and
(k=0, b=3). Measured rows are stored as JSON under ``docs/results/`` (one file per
method family) and ``docs/results.md`` is generated from every ``docs/results/*.json``,
so later work adds rows without touching anyone else's::

    python recipes/results_table.py                      # all heuristics -> heuristics.json
    python recipes/results_table.py --policies mcts --rows docs/results/mcts.json \\
        --policy-kwargs '{"simulations": 100}' --label "MCTS (100 sims)"
    python recipes/results_table.py --render-only        # just regenerate results.md
                                                         # (and the README's summary table)

Rows file format (``docs/results/<name>.json``)::

    {"title": str, "description": str, "rows": [
        {"method": str, "source": str, "rotations": k, "buffer_size": b, "rules": str,
         "oracle": bool | null,
         "cells": {"cut1": {"packed_items": float, "utilization": float,   # in [0, 1]
                            "stderr_utilization": float, "episodes": int,
                            "wall_time_s": float, "cpu_time_s": float}, "cut2": ..., "rs": ...},
         "policy": str, "policy_kwargs": {...}, "command": str}, ...]}

Only ``method``, ``source``, ``rotations``, ``buffer_size``, ``rules`` and ``cells`` (with
``packed_items`` and ``utilization``) are required; a row replaces an earlier one of the
same file with the same method, k, b and rules.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys
import time

from rlpack.atomic import write_text
from rlpack.evaluation import evaluate, load_dataset, set_threads, versions, write_json
from rlpack.policies import HEURISTICS
from rlpack.training import read_metric

DATASETS = {"cut1": "CUT-1", "cut2": "CUT-2", "rs": "RS"}
SETTINGS = ((0, 1), (1, 1), (0, 3))  # (k, b) of the seed paper's tables
RESULTS_DIR = pathlib.Path("docs/results")
ORDER = ("published.json",)  # files listed first; the rest alphabetically
HEURISTICS_NOTE = (
    "The heuristics of rlpack.policies.heuristics (docstrings say exactly what each does): "
    "random = uniform feasible; first-fit = deepest-bottom-left fill; dube2006 = largest buffered "
    "item first, first fit at height-map pivot points (our online reading of Dube & Kanavathy "
    "2006); heightmap-min = least growth of the height map's sum (Wang & Hauser 2019); "
    "boundary-rule = most contact with walls, floor and boxes (our reading of Zhao et al. 2021's "
    "boundary rule); onlinebph = deepest-bottom-left empty-space corner, best-matching item (our "
    "height-map reading of Ha et al. 2017); best = rlpack's two-stage weighted score with a "
    "one-step lookahead of which item types still fit (weights tuned on generated sequences). "
    "All read only the observation (no future items).")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", nargs="+", default=list(HEURISTICS),
                   help="policy names (default: every heuristic)")
    p.add_argument("--policy-kwargs", type=json.loads, default={},
                   help="JSON object passed to every policy's builder")
    p.add_argument("--label", default=None, help="method label (default: the policy name)")
    p.add_argument("--settings", nargs="+", default=[f"{k},{b}" for k, b in SETTINGS],
                   help="k,b pairs (default: 0,1 1,1 0,3)")
    p.add_argument("--datasets", nargs="+", default=list(DATASETS), choices=list(DATASETS))
    p.add_argument("--first", type=int, default=1)
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--rules", default="paper")
    p.add_argument("--rows", default=str(RESULTS_DIR / "heuristics.json"),
                   help="JSON rows file to update (default: %(default)s)")
    p.add_argument("--title", default="rlpack heuristics (measured)")
    p.add_argument("--description", default=HEURISTICS_NOTE, help="rows file description")
    p.add_argument("--markdown", default="docs/results.md", help="output (default: %(default)s)")
    p.add_argument("--render-only", action="store_true", help="only regenerate the markdown")
    p.add_argument("--readme", default="README.md",
                   help="file whose results summary block is regenerated too ('' for none; "
                        "default: %(default)s)")
    p.add_argument("--run-dir", default=None,
                   help="training run the measured policy comes from: its config, frames, "
                        "training time and held-out curve are attached to each measured cell "
                        "as 'training'")
    p.add_argument("--merge", action="store_true",
                   help="add the measured cells to an existing row of the same method, k, b and "
                        "rules instead of replacing it (e.g. one checkpoint per data set)")
    p.add_argument("--threads", type=int, default=1, help="torch and numba threads (default: 1)")
    return p.parse_args(argv)


def measure(policy: str, k: int, b: int, args: argparse.Namespace) -> dict:
    """One row: ``policy`` on every data set of ``args`` at setting (k, b)."""
    cells = {}
    for name in args.datasets:
        data = load_dataset(f"zhao:{name}", args.first, args.num)
        cpu = time.process_time()
        result = evaluate(policy, data, buffer_size=b, rotations=k, rules=args.rules,
                          policy_kwargs=args.policy_kwargs or None)
        cpu = time.process_time() - cpu
        s = result.summary()
        cells[name] = {"packed_items": s["mean"]["packed_items"],
                       "utilization": s["mean"]["utilization"],
                       "stderr_utilization": s["stderr"]["utilization"],
                       "episodes": s["episodes"], "wall_time_s": result.wall_time,
                       "cpu_time_s": cpu, "policy_kwargs": args.policy_kwargs,
                       "command": "python recipes/results_table.py " + shlex.join(sys.argv[1:])}
        print(f"  {policy:14s} k={k} b={b} {DATASETS[name]:6s} "
              f"{s['mean']['packed_items']:5.2f} / {100 * s['mean']['utilization']:5.1f}%  "
              f"({result.wall_time:.1f} s wall, {cpu:.1f} s cpu)", flush=True)
    return {"method": args.label or policy, "source": "measured (rlpack)", "rotations": k,
            "buffer_size": b, "rules": args.rules, "oracle": result.oracle, "cells": cells,
            "policy": policy, "policy_kwargs": args.policy_kwargs,
            "protocol": f"Zhao test files, sequences {args.first}..{args.first + args.num - 1}",
            "command": "python recipes/results_table.py " + shlex.join(sys.argv[1:])}


def training_summary(run_dir: str | pathlib.Path) -> dict:
    """What a training run's folder says about it (``config.json`` and the CSV logs).

    ``wall_time_s`` sums the logged iteration times (held-out evaluations and checkpoint
    writes excluded); ``held_out_eval`` is the ``(frames, utilisation)`` curve.
    """
    run = pathlib.Path(run_dir)
    if not (run / "config.json").is_file():
        raise FileNotFoundError(f"--run-dir {run}: no config.json (not a recipes/train.py run)")
    steps, seconds = read_metric(run, "time/iteration_s")
    summary = {"run_dir": run.as_posix(), "frames": steps[-1], "iterations": len(steps),
               "wall_time_s": round(sum(seconds), 1),
               "config": json.loads((run / "config.json").read_text(encoding="utf-8"))}
    try:
        frames, util = read_metric(run, "eval/utilization")
        summary["held_out_eval"] = [[f, round(u, 4)] for f, u in zip(frames, util)]
    except FileNotFoundError:
        pass
    return summary


def update_rows(path: pathlib.Path, rows: list[dict], title: str, description: str = "",
                merge: bool = False) -> None:
    """Put ``rows`` into the rows file, atomically: a row of the same method, k, b and rules
    is replaced, or with ``merge`` keeps its other cells and takes the new ones (each cell
    records its own ``policy_kwargs``, so per-data-set checkpoints stay traceable)."""
    doc = {"rows": []}
    if path.exists():
        doc = json.loads(path.read_text(encoding="utf-8"))
    doc["title"], doc["description"] = title, description or doc.get("description", "")
    key = lambda r: (r["method"], r["rotations"], r["buffer_size"], r["rules"])  # noqa: E731
    if merge:
        old = {key(r): r for r in doc.get("rows", [])}
        rows = [{**r, **old[key(r)], "cells": {**old[key(r)]["cells"], **r["cells"]}}
                if key(r) in old else r for r in rows]
    new = {key(r) for r in rows}
    doc["rows"] = [r for r in doc.get("rows", []) if key(r) not in new] + rows
    doc["versions"] = versions()
    write_json(path, doc)


def _cell(c: dict | None) -> str:
    if not c:
        return "–"
    text = f"{c['packed_items']:.1f} / {100 * c['utilization']:.1f}%"
    if c.get("stderr_utilization"):
        text += f" ±{100 * c['stderr_utilization']:.1f}"
    return text


def _comparison(docs: list[tuple[pathlib.Path, dict]]) -> list[str]:
    """Lines comparing the best measured non-oracle row per cell with the paper's heuristic row."""
    published = [r for _, d in docs for r in d.get("rows", []) if r["method"].startswith("Heuristic (")]
    measured = [r for _, d in docs for r in d.get("rows", [])
                if r["source"].startswith("measured") and not r.get("oracle")]
    out = []
    for ref in published:
        setting = (ref["rotations"], ref["buffer_size"], ref["rules"])
        rows = [r for r in measured if (r["rotations"], r["buffer_size"], r["rules"]) == setting]
        for d, name in DATASETS.items():
            cands = [r for r in rows if d in r["cells"]]
            if d not in ref["cells"] or not cands:
                continue
            top = max(cands, key=lambda r: r["cells"][d]["utilization"])
            ours, theirs = top["cells"][d]["utilization"], ref["cells"][d]["utilization"]
            verdict = "beats it" if ours > theirs else "does not beat it"
            out.append(f"| k={setting[0]}, b={setting[1]} | {name} | {100 * theirs:.1f}% | "
                       f"{top['method']}: {100 * ours:.1f}% | {100 * (ours - theirs):+.1f} | {verdict} |")
    if not out:
        return []
    return ["## Best measured policy vs the seed paper's heuristic row", "",
            "Best fair (non-oracle) measured utilisation per cell against the seed paper's "
            "heuristic row (Dube & Kanavathy 2006, Table II).", "",
            "| setting | data | paper heuristic | best measured | difference | |",
            "|---|---|---|---|---|---|"] + out + [""]


README_MARKERS = ("<!-- results summary: generated by recipes/results_table.py from docs/results/*.json -->",
                  "<!-- end of results summary -->")
#: rows files that hold no trained network (the rest do)
NOT_TRAINED = ("published.json", "heuristics.json", "mcts.json")


def _short(row: dict) -> str:
    """A row's short name: its ``short`` entry, else its method up to the first detail."""
    return row.get("short") or row["method"].split(" (")[0].split(",")[0]


def _top(rows: list[dict], data: str) -> str:
    """``name pct%`` of the row with the highest utilisation on ``data`` (``–`` if none)."""
    rows = [r for r in rows if data in r["cells"]]
    if not rows:
        return "–"
    top = max(rows, key=lambda r: r["cells"][data]["utilization"])
    return f"{_short(top)} {100 * top['cells'][data]['utilization']:.1f}%"


def _split_bins(docs: list[tuple[pathlib.Path, dict]]) -> tuple[list, list[tuple[str, dict]]]:
    """``docs`` with only the Zhao-protocol rows, and the ``(title, row)`` of rows with a
    ``bin`` entry (generated data at any bin, ``recipes/bins_results.py``: own section)."""
    protocol, other = [], []
    for p, d in docs:
        rows = d.get("rows", [])
        keep = [r for r in rows if "bin" not in r]
        other += [(d.get("title", p.stem), r) for r in rows if r not in keep]
        protocol.append((p, {**d, "rows": keep}))
    return protocol, other


#: Zhao et al. 2021's public reproduction, the policy network alone (k=0, b=1): the
#: figures issue 13 sets as the second target (no packed-items counts were given)
PUBLIC_REPRODUCTION = {"cut1": 0.751, "cut2": 0.679, "rs": 0.522}


def _pm(paired: dict | None) -> str:
    """``+0.60 ± 1.77 (38/26/36)`` in points from a paired entry (``–`` if none)."""
    if not paired:
        return "–"
    return (f"{100 * paired['mean']:+.2f} ± {100 * paired['stderr']:.2f} "
            f"({paired['wins']}/{paired['ties']}/{paired['losses']})")


def _search_pm(search: dict | None) -> str:
    """A search entry of the cells table: :func:`_pm` of its difference to the network, with
    its budget when it is not the tables' 100 simulations, and its difference on 101..300
    when it was run there too (``cell_results.py --search-further``).

    Examples:
        >>> paired = {"mean": 0.01, "stderr": 0.005, "wins": 3, "ties": 5, "losses": 2}
        >>> _search_pm({"simulations": 400, "search_minus_network": paired})
        '+1.00 ± 0.50 (3/5/2; 400 sims)'
        >>> _search_pm({"simulations": 100, "search_minus_network": paired})
        '+1.00 ± 0.50 (3/5/2)'
        >>> _search_pm({"simulations": 100, "search_minus_network": paired,
        ...             "further": {"search_minus_network": paired}})
        '+1.00 ± 0.50 (3/5/2); 101..300: +1.00 ± 0.50 (3/5/2)'
    """
    text = _pm((search or {}).get("search_minus_network"))
    sims = (search or {}).get("simulations", 100)
    if text != "–" and sims != 100:
        text = f"{text[:-1]}; {sims} sims)"
    further = (search or {}).get("further")
    return f"{text}; 101..300: {_pm(further['search_minus_network'])}" if further else text


def _training_chain(training: dict) -> list[dict]:
    """A cell's training records, first stage first (each continuation keeps its start's
    record under ``earlier``)."""
    chain = []
    while training:
        chain.append(training)
        training = training.get("earlier") or {}
    return chain[::-1]


def _training_text(chain: list[dict]) -> str:
    """Stages, minutes and frames over a training chain; minutes a record lost are said."""
    stages = []
    if any(t.get("pretrain_teacher") for t in chain):
        stages.append(f"supervised ({next(t['pretrain_teacher'] for t in chain if t.get('pretrain_teacher'))})")
    if any(t.get("rl_stage") for t in chain):
        stages.append("self-critical RL")
    if any(t.get("search_updates") for t in chain):
        stages.append("search loop")
    known = [t["minutes"] for t in chain if t.get("minutes") is not None]
    lost = len(chain) - len(known)
    minutes = (f"{sum(known):.0f} min" if known else "minutes not recorded") + (
        f" (+ {lost} run{'s' * (lost > 1)} whose minutes were not recorded)" if known and lost else "")
    frames = sum(int(t.get("frames", 0)) for t in chain)
    updates = sum(int(t.get("rl_updates", 0)) for t in chain)
    some = "at least " if any("frames" not in t for t in chain) else ""
    return (" + ".join(stages) + f"; {minutes}; {some}{frames / 1e6:.2f} M frames"
            + (f"; {updates} RL updates recorded" if updates else ""))


def _generated_checks(path: pathlib.Path) -> dict[tuple[str, str], dict]:
    """(cell, network digest) -> its row of ``recipes/generated_check.py`` with the most
    sequences (none when the file is missing)."""
    rows = json.loads(path.read_text(encoding="utf-8"))["rows"] if path.exists() else []
    picked: dict[tuple[str, str], dict] = {}
    for row in sorted(rows, key=lambda r: r["network_minus_best"]["sequences"]):
        picked[(row["cell"], row["network_sha256"])] = row
    return picked


def _generated_pm(row: dict | None) -> str:
    """``_pm`` of a generated check, with its sequence count.

    Examples:
        >>> _generated_pm({"network_minus_best": {"mean": 0.01, "stderr": 0.002, "wins": 5,
        ...                "ties": 3, "losses": 2, "sequences": 10}})
        '+1.00 ± 0.20 (5/3/2; 10 seqs)'
        >>> _generated_pm(None)
        '–'
    """
    if row is None:
        return "–"
    d = row["network_minus_best"]
    return (f"{100 * d['mean']:+.2f} ± {100 * d['stderr']:.2f} "
            f"({d['wins']}/{d['ties']}/{d['losses']}; {d['sequences']} seqs)")


def _cells_section(studies: pathlib.Path, published: list[dict]) -> list[str]:
    """Per cell: the committed network on Zhao's 1..100 and 101..300 paired against
    ``best``, its search rows paired against it, where it stands against the published
    figures, and how it was trained (``docs/studies/cells.json``, ``recipes/cell_results.py``)."""
    if not studies.exists():
        return []
    cells = json.loads(studies.read_text(encoding="utf-8")).get("cells", {})
    generated = _generated_checks(studies.parent / "generated_check.json")

    def target(k: int, b: int, data: str, name: str) -> float | None:
        row = next((r for r in published if (r["rotations"], r["buffer_size"]) == (k, b)
                    and name in r["method"] and data in r["cells"]), None)
        return None if row is None else row["cells"][data]["utilization"]

    lines = ["## Trained networks, cell by cell", "",
             "Each cell's committed network (`docs/results/networks/CELL.pt`), greedy and "
             "non-oracle, trained on generated sequences of its data set only and selected on "
             "held-out generated ones. Paired differences are in points of utilisation, ± the "
             "paired standard error (wins/ties/losses): against `best` on Zhao's sequences "
             "1..100 and on 101..300 (never used for training or selection), and on fresh generated "
             "sequences of the cell's data set (`python recipes/generated_check.py`); the search rows "
             "(non-oracle, 100 simulations unless the entry says otherwise, the network as prior) "
             "against the network alone on 1..100 (and on 101..300 where the entry says so: "
             "`--search-further`). The published columns give the figure and the network's distance to it "
             "(not paired: the papers give means only). From `docs/studies/cells.json` "
             "(`python recipes/cell_results.py --cells CELL --simulations 100 [--root-selection halving]`; "
             "the value-leaf search, PUCT with the leaves scored by the cell's value network instead "
             "of rollouts: `python recipes/fit_value.py --cell CELL`, then `--leaf-eval utilization`; the "
             "mixed-leaf search, each leaf scored half by that value and half by a greedy rollout, "
             "AlphaGo's lambda = 0.5: `--leaf-eval mixed`).", "",
             "| cell | network, 1..100 | − best, 1..100 | − best, 101..300 | − best, generated "
             "| PUCT search − network "
             "| halving search − network | value-leaf search − network | mixed-leaf search − network "
             "| Zhao et al. 2021 "
             "| public reproduction | Puche & Lee 2022 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    commands = []
    for name, cell in cells.items():
        if "test" not in cell or " " in name:  # only the nine committed cells
            continue
        k, b = (int(part[1:]) for part in name.split("_")[1:])
        data = name.split("_")[0]
        ours = cell["test"]["network"]["utilization"]
        published_cols = []
        for value in (target(k, b, data, "Zhao"), PUBLIC_REPRODUCTION.get(data) if (k, b) == (0, 1) else None,
                      target(k, b, data, "Puche & Lee")):
            published_cols.append("–" if value is None else f"{100 * value:.1f} ({100 * (ours - value):+.1f})")
        search = [_search_pm(cell.get(key)) for key in ("search", "search_halving", "search_value", "search_mixed")]
        lines.append(f"| {name} | {100 * ours:.1f}% | {_pm(cell['test'].get('network_minus_best'))} | "
                     f"{_pm((cell.get('further') or {}).get('network_minus_best'))} | "
                     f"{_generated_pm(generated.get((name, cell.get('network_sha256'))))} | "
                     + " | ".join(search + published_cols) + " |")
        chain = _training_chain(cell.get("training") or {})
        commands.append(f"- `{name}`: {_training_text(chain)}. "
                        + "; then ".join(f"`{t['command']}`" for t in chain if t.get("command")))
    return lines + ["", "How each network was made (stages, CPU minutes and frames over all its "
                    "runs, one thread each beside other work on 2 cores; the commands in order):",
                    ""] + commands + [""]


def _bins_section(rows: list[tuple[str, dict]]) -> list[str]:
    """The "Larger bins" tables: per bin, utilisation and the paired gap to ``best``."""
    if not rows:
        return []
    lines = ["## Larger bins", "",
             "Generated CUT-1 / CUT-2 / RS with item sides scaled to the bin (2..5 at 10 is 4..10 at "
             "20, 6..16 at 32; `rlpack.data.resolve_size_range`), k=0, b=1, rules \"paper\"; the "
             "10x10x10 table is the same generated protocol, for reference (not Zhao's files). Each "
             "cell: utilisation ± its standard error, then the paired difference against `best` "
             "on the same sequences (± its standard error; wins/ties/losses). Networks were "
             "trained at 10x10x10 and act zero-shot (`load_network(path, bin_size=...)`: the conv "
             "trunk and policy head move), or were fine-tuned at the size where the row says "
             "so (on generated training sequences, never these). Rows: `recipes/bins_results.py`; "
             "see `docs/bins.md`.", ""]
    for size in sorted({tuple(r["bin"]) for _, r in rows}):
        lines += [f"### {'x'.join(map(str, size))}", "",
                  "| method | " + " | ".join(DATASETS.values()) + " | sequences |",
                  "|---|" + "---|" * len(DATASETS) + "---|"]
        for _, r in (t for t in rows if tuple(t[1]["bin"]) == size):
            cells = []
            for d in DATASETS:
                c = r["cells"].get(d)
                text = "–" if not c else f"{100 * c['utilization']:.1f}% ±{100 * c['stderr_utilization']:.1f}"
                if c and "paired_vs_best" in c:
                    g = c["paired_vs_best"]
                    text += (f" ({100 * g['mean']:+.1f} ±{100 * g['stderr']:.1f}; "
                             f"{g['wins']}/{g['ties']}/{g['losses']})")
                cells.append(text)
            num = max((c.get("episodes", 0) for c in r["cells"].values()), default=0)
            lines.append(f"| {r['method']} | " + " | ".join(cells) + f" | {num} |")
        lines.append("")
    return lines


def render_summary(results_dir: pathlib.Path) -> str:
    """The README's compact table: per cell the best heuristic, the best trained network
    (any non-oracle measured row outside heuristics / MCTS), the seed paper and Zhao et al."""
    docs = {p.name: d for p, d in _split_bins([(p, json.loads(p.read_text(encoding="utf-8")))
                                               for p in sorted(results_dir.glob("*.json"))])[0]}
    rows = [(name, r) for name, d in docs.items() for r in d.get("rows", []) if not r.get("oracle")]
    lines = ["| k, b | data | best heuristic | best trained network | Puche & Lee 2022 | Zhao et al. 2021 |",
             "|---|---|---|---|---|---|"]
    for k, b in SETTINGS:
        cell = [(n, r) for n, r in rows if (r["rotations"], r["buffer_size"], r["rules"]) == (k, b, "paper")]
        kinds = {
            "heuristic": [r for n, r in cell if n == "heuristics.json"],
            "trained": [r for n, r in cell if n not in NOT_TRAINED and r["source"].startswith("measured")],
            "paper": [r for n, r in cell if n == "published.json" and "Puche & Lee" in r["method"]],
            "zhao": [r for n, r in cell if n == "published.json" and "Zhao" in r["method"]],
        }
        for data, label in DATASETS.items():
            tops = [_top(kinds[kind], data) for kind in ("heuristic", "trained")]
            published = [f"{100 * r['cells'][data]['utilization']:.1f}%" if r else "–"
                         for r in (next((r for r in kinds[kind] if data in r["cells"]), None)
                                   for kind in ("paper", "zhao"))]
            lines.append(f"| {k}, {b} | {label} | " + " | ".join(tops + published) + " |")
    return "\n".join(lines) + "\n"


def update_readme(path: pathlib.Path, summary: str) -> bool:
    """Replace the text between :data:`README_MARKERS` in ``path``; False if it has no markers."""
    text = path.read_text(encoding="utf-8")
    start, end = README_MARKERS
    if start not in text or end not in text:
        return False
    head, rest = text.split(start, 1)
    write_text(path, head + start + "\n" + summary + end + rest.split(end, 1)[1])
    return True


def render_markdown(results_dir: pathlib.Path) -> str:
    """``docs/results.md`` text from every rows file in ``results_dir``."""
    files = sorted(results_dir.glob("*.json"), key=lambda p: (p.name not in ORDER, p.name))
    docs, other_bins = _split_bins([(p, json.loads(p.read_text(encoding="utf-8"))) for p in files])
    settings = sorted({(r["rotations"], r["buffer_size"], r["rules"])
                       for _, d in docs for r in d.get("rows", [])},
                      key=lambda s: (s[2] != "paper", s[0] > 0 and s[1] > 1, s[1], s[0]))
    lines = [
        "# Results",
        "",
        "<!-- generated by `python recipes/results_table.py`; edit docs/results/*.json, not this file -->",
        "",
        "Average packed items / space utilisation (%) on the seed paper's protocol: Zhao et "
        "al. (2021)'s test sets CUT-1, CUT-2 and RS, sequences 1..100 (upstream's test "
        "script skips index 0), 10x10x10 bin, support rule set \"paper\" (Puche & Lee 2022, "
        "Problem Setting). `±` is the standard error of the mean utilisation over the 100 "
        "sequences. Published rows are copied from the papers (cited); measured rows come "
        "from `recipes/results_table.py`. k = extra orientations (k=1: 90° about z), "
        "b = buffer size.",
        "",
        "Regenerate: `python recipes/results_table.py` (every heuristic, all 9 cells; under a minute "
        "single-threaded here), or `python recipes/results_table.py --render-only` after adding a "
        "rows file.",
        "",
    ]
    for k, b, rules in settings:
        lines += [f"## k={k}, b={b}" + ("" if rules == "paper" else f", rules {rules}"), "",
                  "| method | " + " | ".join(DATASETS.values()) + " | source |",
                  "|---|" + "---|" * len(DATASETS) + "---|"]
        for _, doc in docs:
            for r in doc.get("rows", []):
                if (r["rotations"], r["buffer_size"], r["rules"]) != (k, b, rules):
                    continue
                cells = " | ".join(_cell(r["cells"].get(d)) for d in DATASETS)
                lines.append(f"| {r['method']} | {cells} | {r['source']} |")
        lines.append("")
    lines += _cells_section(results_dir.parent / "studies" / "cells.json",
                            [r for p, d in docs if p.name == "published.json" for r in d.get("rows", [])])
    lines += _comparison(docs)
    lines += _bins_section(other_bins)
    timing = [(d.get("title", p.stem), r) for p, d in docs for r in d.get("rows", [])
              if any("wall_time_s" in c for c in r["cells"].values())]
    if timing:
        lines += ["## Evaluation time", "",
                  "Seconds per cell of 100 sequences (wall / CPU; – where only wall time was kept), "
                  "batched in one env, measured on a shared, loaded 2-core machine.", "",
                  "| method | k | b | " + " | ".join(DATASETS.values()) + " |",
                  "|---|---|---|" + "---|" * len(DATASETS)]
        for _, r in timing:
            t = [f"{c['wall_time_s']:.1f} / " + (f"{c['cpu_time_s']:.1f}" if "cpu_time_s" in c else "–")
                 if (c := r["cells"].get(d)) else "–" for d in DATASETS]
            lines.append(f"| {r['method']} | {r['rotations']} | {r['buffer_size']} | " + " | ".join(t) + " |")
        lines.append("")
    lines += ["## Sources", ""] + [f"- `docs/results/{p.name}` ({d.get('title', p.stem)}): "
                                   f"{d.get('description', '')}".rstrip(": ") for p, d in docs]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    set_threads(args.threads)
    if not args.render_only:
        rows = []
        for setting in args.settings:
            k, b = (int(v) for v in setting.split(","))
            for policy in args.policies:
                rows.append(measure(policy, k, b, args))
                if args.run_dir:  # per cell: with --merge a row's cells may come from several runs
                    summary = training_summary(args.run_dir)
                    for cell in rows[-1]["cells"].values():
                        cell["training"] = summary
        update_rows(pathlib.Path(args.rows), rows, args.title, args.description, args.merge)
    out = pathlib.Path(args.markdown)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, render_markdown(pathlib.Path(args.rows).parent))
    print(f"wrote {out}")
    summary = render_summary(pathlib.Path(args.rows).parent)
    if args.readme and update_readme(pathlib.Path(args.readme), summary):
        print(f"updated the results summary in {args.readme}")


if __name__ == "__main__":
    main()
