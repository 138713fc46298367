"""Shared test helpers: a slow, obviously-correct per-cell reference of the packing world.

The ``ref`` fixture bundles plain-Python versions of the rules and the placement
physics, written from the issue's words rather than from ``rlpack.envs.core``, so
the vectorised code can be checked against them cell by cell. Height maps are
indexed ``hm[x][y]``; an item ``(w, l, h)`` at FLB ``(x, y)`` covers
``x..x+w-1, y..y+l-1`` and rests on the highest cell under it.
"""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import pytest
import torch

# The suite runs many tiny tensor ops; on a 2-core machine one intra-op thread is
# several times faster for them than two (and avoids oversubscription with numba).
torch.set_num_threads(1)

# rule name -> (percent, corner test) branches; "over" is strictly greater
_BRANCHES = {
    "paper": ((60, lambda c: c == 4), (80, lambda c: c >= 3), (95, lambda c: True)),
    "zhao2021": ((50, lambda c: c == 4), (85, lambda c: c == 3), (95, lambda c: True)),
}


def ref_rule(rule, supported: int, area: int, corners: int) -> bool:
    """Whether a resting item is stable under ``rule`` (a name or a callable)."""
    if callable(rule):
        args = (torch.tensor([supported]), torch.tensor([area]), torch.tensor([corners]))
        return bool(rule(*args)[0])
    if rule == "full":
        return supported == area
    share = Fraction(supported, area)
    return any(share > Fraction(p, 100) and ok(corners) for p, ok in _BRANCHES[rule])


def ref_cell(hm, size, height: int, x: int, y: int):
    """``(rest, supported, corners, under_ceiling)`` of one placement, or None past a wall."""
    W, L = len(hm), len(hm[0])
    w, l, h = (int(s) for s in size)
    if w <= 0 or l <= 0 or x + w > W or y + l > L:
        return None
    cells = [hm[i][j] for i in range(x, x + w) for j in range(y, y + l)]
    rest = max(cells)
    supported = sum(c == rest for c in cells)
    corner_cells = [(x, y), (x + w - 1, y), (x, y + l - 1), (x + w - 1, y + l - 1)]
    corners = sum(hm[i][j] == rest for i, j in corner_cells)
    return rest, supported, corners, rest + h <= height


def ref_feasible(hm, size, height: int, x: int, y: int, rule) -> bool:
    """Inside the walls, under the ceiling, and on the floor or stable under ``rule``."""
    cell = ref_cell(hm, size, height, x, y)
    if cell is None or not cell[3]:
        return False
    rest, supported, corners, _ = cell
    return rest == 0 or ref_rule(rule, supported, int(size[0]) * int(size[1]), corners)


def ref_mask(hm, sizes, height: int, rule) -> torch.Tensor:
    """``[M, W, L]`` feasibility of every size at every position, one cell at a time."""
    hm = hm.tolist() if isinstance(hm, torch.Tensor) else hm
    sizes = sizes.tolist() if isinstance(sizes, torch.Tensor) else sizes
    W, L = len(hm), len(hm[0])
    out = [[[ref_feasible(hm, s, height, x, y, rule) for y in range(L)] for x in range(W)]
           for s in sizes]
    return torch.tensor(out, dtype=torch.bool).reshape(len(sizes), W, L)


def ref_place(hm, size, x: int, y: int):
    """Drop one item: ``(new height map as lists, rest z)``."""
    hm = [list(col) for col in (hm.tolist() if isinstance(hm, torch.Tensor) else hm)]
    w, l, h = (int(s) for s in size)
    z = max(hm[i][j] for i in range(x, x + w) for j in range(y, y + l))
    for i in range(x, x + w):
        for j in range(y, y + l):
            hm[i][j] = z + h
    return hm, z


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--device", default="cpu",
                     help="torch device for the tests that take one (the `device` fixture: env, "
                          "models, planner, losses, replay, a tiny alphabpp run); default cpu")


@pytest.fixture(scope="session")
def device(request: pytest.FixtureRequest) -> torch.device:
    """The ``--device`` the suite was asked to run on (checked: a missing GPU is an error)."""
    from rlpack.cli import check_device

    return torch.device(check_device(request.config.getoption("--device")))


@pytest.fixture(scope="session")
def ref() -> SimpleNamespace:
    """The per-cell reference: ``rule``, ``cell``, ``feasible``, ``mask``, ``place``."""
    return SimpleNamespace(rule=ref_rule, cell=ref_cell, feasible=ref_feasible, mask=ref_mask,
                           place=ref_place)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module: the search's torch path is many small ops, and on a
    busy 2-core machine one thread is far faster (use: ``pytestmark = pytest.mark.usefixtures``)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
