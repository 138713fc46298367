"""The nine cells of the seed paper's tables, and one training config per cell.

Puche & Lee 2022 (Tables II-III) report every method on three data sets (CUT-1,
CUT-2, RS) in three settings: ``(k=0, b=1)``, ``(k=1, b=1)`` and ``(k=0, b=3)``, with
``k`` extra orientations and a buffer of ``b`` items, on a 10x10x10 bin under the
"paper" support rules. :data:`CELLS` is the one table of those settings (plus the
teacher of each cell's supervised stage); :func:`cell_config` lays a cell over the
shared campaign recipe :data:`CAMPAIGN` (supervised fit to the teacher, then the
self-critical RL stage, then the paper's search loop for whatever budget is left),
and :func:`render_config` writes it as the YAML file that
``recipes/train.py --algo alphabpp --config recipes/configs/cells/NAME.yaml`` reads.
``python -m rlpack.algorithms.cells`` rewrites those files from this table.

A cell's committed network lives at ``docs/results/networks/NAME.pt``.

Examples:
    >>> sorted(CELLS)[:3]
    ['cut1_k0_b1', 'cut1_k0_b3', 'cut1_k1_b1']
    >>> cell = CELLS["cut2_k0_b3"]
    >>> cell.data, cell.rotations, cell.buffer_size, cell.teacher
    ('cut2', 0, 3, 'best')
    >>> cell_config("rs_k1_b1")["rotations"]
    1
"""

from __future__ import annotations

import argparse
import pathlib
from dataclasses import dataclass
from typing import Any

__all__ = ["CAMPAIGN", "CELLS", "Cell", "cell_config", "render_config", "write_configs"]

CONFIG_DIR = pathlib.Path("recipes/configs/cells")
NETWORK_DIR = pathlib.Path("docs/results/networks")


@dataclass(frozen=True)
class Cell:
    """One table cell: data set, extra orientations ``k``, buffer ``b``, SL teacher."""

    data: str
    rotations: int
    buffer_size: int
    teacher: str = "best"

    @property
    def name(self) -> str:
        """``{data}_k{k}_b{b}``, e.g. ``cut1_k0_b1``."""
        return f"{self.data}_k{self.rotations}_b{self.buffer_size}"

    @property
    def network_path(self) -> pathlib.Path:
        """Where the cell's selected network is committed."""
        return NETWORK_DIR / f"{self.name}.pt"


CELLS: dict[str, Cell] = {c.name: c for c in (
    Cell(data, k, b) for data in ("cut1", "cut2", "rs") for k, b in ((0, 1), (1, 1), (0, 3)))}

#: The recipe every cell shares (64x6 nets; stage sizes measured in the CUT-1 run of
#: recipes/configs/alphabpp_cpu_rl.yaml, where they took 20 + 75 CPU minutes in float32).
CAMPAIGN: dict[str, Any] = {
    "bin_size": [10, 10, 10],
    "rules": "paper",
    "net_width": 64,
    "net_depth": 6,
    "precision": "auto",
    # stage 1: supervised fit to the teacher's moves
    "pretrain_episodes": 16000,
    "pretrain_epochs": 4,
    "pretrain_lr_decay": 0.7,
    "lr": 0.0005,
    # stage 2: self-critical policy gradient against the greedy network
    "rl_iterations": 4000,
    "rl_sequences": 32,
    "rl_samples": 4,
    "rl_lr": 0.00002,
    # stage 3: the paper's search loop (non-oracle search, paired baselines)
    "num_envs": 64,
    "steps_per_iteration": 2,
    "simulations": 24,
    "oracle": False,
    "search_baseline": "step",
    "rollout_temperature": 0.0,
    "search_dtype": "bfloat16",
    "replay_size": 150000,
    "augment": True,
    "min_replay": 2048,
    "batch_size": 256,
    "updates_per_iteration": 6,
    "lr_step": 3000,
    "lr_gamma": 0.5,
    "iterations": 1200,  # the run's total: iteration 1 is the supervised stage and the first
    #                      RL update, each later update one more: 1200 RL updates and no
    #                      search iteration; raise it (e.g. --iterations 5200) for stage 3
    # selection on held-out generated sequences (eval_seed), never a test set
    "eval_every": 25,
    "eval_num": 200,
    "checkpoint_every": 25,
    "threads": 1,
    "device": "cpu",
}


def cell_config(name: str) -> dict[str, Any]:
    """The full alphabpp config (field -> value) of cell ``name``.

    Raises:
        ValueError: an unknown cell (the message lists the known ones).
    """
    if name not in CELLS:
        raise ValueError(f"unknown cell {name!r}; known: {sorted(CELLS)}")
    cell = CELLS[name]
    return {"data": cell.data, "eval_data": cell.data, "rotations": cell.rotations,
            "buffer_size": cell.buffer_size, "pretrain_teacher": cell.teacher, **CAMPAIGN}


def render_config(name: str) -> str:
    """Cell ``name``'s config as YAML text (a header saying where it comes from)."""
    import yaml  # pyyaml: a dependency of wandb, also listed in ours

    cell = CELLS[name] if name in CELLS else None
    if cell is None:
        cell_config(name)  # raises the named error
    header = (f"# Cell {name} of the seed paper's tables: {cell.data}, k={cell.rotations}, "
              f"b={cell.buffer_size}, teacher {cell.teacher!r}.\n"
              "# Generated from rlpack/algorithms/cells.py (python -m rlpack.algorithms.cells);\n"
              "# edit the table there, not this file. --iterations caps the whole run (the\n"
              "# supervised stage and each RL update count one each). Run it with\n"
              f"#   python recipes/train.py --algo alphabpp --config {CONFIG_DIR / (name + '.yaml')} "
              f"--run-dir runs/{name}\n")
    return header + yaml.safe_dump(cell_config(name), sort_keys=False)


def write_configs(directory: pathlib.Path = CONFIG_DIR) -> list[pathlib.Path]:
    """Write every cell's YAML file under ``directory``; returns the paths."""
    from rlpack.atomic import write_text

    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in CELLS:
        path = directory / f"{name}.yaml"
        write_text(path, render_config(name))
        paths.append(path)
    return paths


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Write recipes/configs/cells/*.yaml from CELLS.")
    parser.add_argument("--out", type=pathlib.Path, default=CONFIG_DIR)
    for written in write_configs(parser.parse_args().out):
        print(written)
