"""Your own boxes in centimetres: read them, put them on the env's grid, write the plan back in cm.

rlpack packs on a grid of cells (a height map); real boxes have sizes in cm. Pick a
cell size (the grid resolution, in cm): the bin becomes ``floor(bin / cell)`` cells
per axis (a leftover strip narrower than a cell stays unused) and every box side is
rounded *up* to whole cells, so the real box always fits inside the cells reserved
for it. A box that does not fit the bin's grid as given (each side at most the
bin's, as the env requires) is refused with an error naming it.

Box files:

* CSV with a header row naming the columns ``w``, ``l``, ``h`` (other columns, such as
  a name or an id, are ignored): one box per row, in arrival order;
* JSON: a list of ``[w, l, h]`` lists, or of objects with keys ``w``, ``l``, ``h``.

The plan :func:`plan_in_cm` writes says its unit (``"unit": "cm"``) and gives, per
placed box, its index in the file, its size as placed (turned when the policy
turned it) and its front-left-bottom corner, all in cm.

Examples:
    >>> grid = to_grid([[32.5, 20.0, 18.0]], bin_cm=(120, 100, 100), cell_cm=10)
    >>> grid.bin_size, grid.items
    ((12, 10, 10), [[4, 2, 2]])
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import pathlib
from dataclasses import dataclass
from typing import Sequence

__all__ = ["Grid", "plan_in_cm", "read_boxes", "to_grid"]

_COLUMNS = ("w", "l", "h")
#: tolerance so that 30.0000001 cm on a 10 cm grid stays 3 cells
_EPS = 1e-6


@dataclass(frozen=True)
class Grid:
    """Boxes and a bin on the grid.

    Attributes:
        bin_size: ``(W, L, H)`` of the bin in cells.
        items: each box's ``[w, l, h]`` in cells, in arrival order.
        cell_cm: the cell size in cm.
        bin_cm: the bin as given, in cm.
        boxes_cm: the boxes as given, in cm.
    """

    bin_size: tuple[int, int, int]
    items: list[list[int]]
    cell_cm: float
    bin_cm: tuple[float, float, float]
    boxes_cm: list[list[float]]


def read_boxes(path: str | os.PathLike) -> list[list[float]]:
    """Box sizes ``[w, l, h]`` (cm) from a CSV or JSON file, in arrival order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not ``.csv`` / ``.json``, a missing column, or a size that is not a number.
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no box file {path}")
    if path.suffix.lower() == ".csv":
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in _COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ValueError(f"{path}: the header must name the columns w, l, h; missing {missing}")
            rows = [[row[c] for c in _COLUMNS] for row in reader]
    elif path.suffix.lower() == ".json":
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, list):
            raise ValueError(f"{path}: expected a JSON list of boxes")
        rows = [[box[c] for c in _COLUMNS] if isinstance(box, dict) else box for box in data]
    else:
        raise ValueError(f"{path}: box files are .csv or .json, got {path.suffix!r}")
    boxes = []
    for i, row in enumerate(rows):
        try:
            if len(row) != 3:
                raise ValueError
            boxes.append([float(v) for v in row])
        except (TypeError, ValueError):
            raise ValueError(f"{path}: box {i} is {row!r}, expected three sizes w, l, h in cm") from None
    if not boxes:
        raise ValueError(f"{path}: holds no boxes")
    return boxes


def to_grid(boxes_cm: Sequence[Sequence[float]], bin_cm: Sequence[float], cell_cm: float) -> Grid:
    """Put boxes and a bin given in cm on a grid of ``cell_cm`` cells.

    Args:
        boxes_cm: ``[w, l, h]`` per box, in cm.
        bin_cm: ``(W, L, H)`` of the bin, in cm.
        cell_cm: the grid resolution: the side of one cell, in cm.

    Returns:
        The :class:`Grid`: the bin rounded down to whole cells, each box rounded up.

    Raises:
        ValueError: a non-positive cell, bin or box size; a bin smaller than one cell;
            or boxes that do not fit the bin's grid (all of them are named, in cm).

    Examples:
        >>> try:
        ...     to_grid([[130, 20, 20]], bin_cm=(120, 100, 100), cell_cm=10)
        ... except ValueError as error:
        ...     print(str(error).split(": ", 1)[1])
        box 0 [130, 20, 20] cm = [13, 2, 2] cells, too long along w
    """
    cell = float(cell_cm)
    if not cell > 0:
        raise ValueError(f"the cell size must be positive, got {cell_cm!r} cm")
    bin_cm = tuple(float(s) for s in bin_cm)
    if len(bin_cm) != 3 or min(bin_cm) <= 0:
        raise ValueError(f"the bin must be three positive sizes (W, L, H) in cm, got {bin_cm}")
    bin_size = tuple(math.floor(s / cell + _EPS) for s in bin_cm)
    if min(bin_size) < 1:
        raise ValueError(f"the bin {_cm(bin_cm)} cm is smaller than one {cell:g} cm cell along an axis")
    items, problems = [], []
    for i, box in enumerate(boxes_cm):
        box = [float(s) for s in box]
        if len(box) != 3 or min(box) <= 0:
            raise ValueError(f"box {i}: {box} is not three positive sizes in cm")
        cells = [math.ceil(s / cell - _EPS) for s in box]
        long = [axis for axis, c, b in zip(_COLUMNS, cells, bin_size) if c > b]
        if long:
            problems.append(f"box {i} [{_cm(box, ', ')}] cm = {cells} cells, too long along "
                            + ", ".join(long))
        items.append(cells)
    if problems:
        raise ValueError(f"{len(problems)} box(es) cannot fit the bin {_cm(bin_cm)} cm "
                         f"({' x '.join(map(str, bin_size))} cells of {cell:g} cm): " + "; ".join(problems))
    return Grid(bin_size, items, cell, bin_cm, [[float(s) for s in b] for b in boxes_cm])


def plan_in_cm(record: dict, grid: Grid) -> dict:
    """The placement plan of one episode (a ``placements.jsonl`` record) in cm.

    Args:
        record: an episode record of :func:`rlpack.evaluation.evaluate` run on ``grid.items``.
        grid: the :class:`Grid` the boxes were put on.

    Returns:
        ``{"unit": "cm", "cell_cm", "bin_cm", "bin_cells", "rotations", "placements":
        [{"box": i, "size": [w, l, h], "position": [x, y, z]}, ...], "packed_boxes",
        "unplaced_boxes", "utilization"}``: ``box`` indexes the box file, ``size`` is the
        real box as placed (turned if the policy turned it) and ``position`` its
        front-left-bottom corner, both in cm; ``utilization`` is the volume of the
        real boxes placed over the bin's volume (both in cm).
    """
    cell = grid.cell_cm
    placements, volume = [], 0.0
    for p in record["placements"]:
        i = int(p["item"])
        given = grid.items[i]
        # the turn that gives the placed cells; with equal sides any matching turn fits the cells
        turn = next(t for t in itertools.permutations(range(3))
                    if [given[a] for a in t] == list(p["size"]))
        size = [grid.boxes_cm[i][a] for a in turn]
        placements.append({"box": i, "size": size, "position": [c * cell for c in p["position"]]})
        volume += math.prod(size)
    placed = {p["box"] for p in placements}
    return {"unit": "cm", "cell_cm": cell, "bin_cm": list(grid.bin_cm), "bin_cells": list(grid.bin_size),
            "rotations": int(record["rotations"]), "placements": placements,
            "packed_boxes": len(placements),
            "unplaced_boxes": [i for i in range(len(grid.items)) if i not in placed],
            "utilization": volume / math.prod(grid.bin_cm)}


def _cm(sizes: Sequence[float], sep: str = " x ") -> str:
    return sep.join(f"{s:g}" for s in sizes)
