"""Pure batched functions of the packing world: orientations, actions, masks, placement.

Everything here is stateless tensor code over a batch ``N`` of bins; the TorchRL
env (:mod:`rlpack.envs.packing`), the heuristics and the planner all call it.

Conventions:
    * a height map is ``[N, W, L]`` int64, index ``[n, x, y]``;
    * an item size is ``(w, l, h)``: its extent along x, y, z;
    * a placement puts the item's front-left-bottom (FLB) corner at ``(x, y)``:
      it covers cells ``x..x+w-1, y..y+l-1`` and rests at
      ``z = max(height_map[x:x+w, y:y+l])``; those cells become ``z + h``;
    * the flat action is ``((slot * (k+1) + o) * W + x) * L + y``.

Orientations (``ORIENTATIONS[k]``) are axis permutations; the oriented size is
``size[perm]``. The order is fixed and duplicates (cubes, ``w == l``) are kept,
so the action layout never depends on the item:

    k=0: (w, l, h)
    k=1: (w, l, h), (l, w, h)                                  [the paper's k=1]
    k=5: (w, l, h), (l, w, h), (w, h, l), (h, w, l), (l, h, w), (h, l, w)

Two backends compute the same placement statistics: ``"torch"`` (patches via
``unfold``; any device) and ``"numba"`` (a compiled loop, CPU only, about an
order of magnitude faster there). ``"auto"`` picks numba for CPU tensors when
numba imports. Tests check both give identical results.

Examples:
    >>> import torch
    >>> from rlpack.envs import core
    >>> hm = torch.zeros(1, 4, 4, dtype=torch.long)
    >>> mask = core.feasible_mask(hm, torch.tensor([[[2, 3, 1]]]), height=4, rule="paper")
    >>> mask.shape, int(mask.sum())  # 3 x-positions, 2 y-positions
    (torch.Size([1, 1, 4, 4]), 6)
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .rules import SupportRule, get_rule
from .window import _window

try:  # numba is a dependency, but keep the torch path working without it
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _numba = None

# Threads: numba's default OpenMP layer leaves its threads spinning after a parallel
# loop; on a small shared CPU they then slow every torch op of the process (measured:
# a network forward 18x slower after one search). The "workqueue" layer does not spin
# and was also faster for our kernels. It is a process-wide numba setting, chosen here
# (the first rlpack module to use numba) only when the user has not picked one.
if _numba is not None and "NUMBA_THREADING_LAYER" not in os.environ:
    _numba.config.THREADING_LAYER = "workqueue"

ORIENTATIONS: dict[int, tuple[tuple[int, int, int], ...]] = {
    0: ((0, 1, 2),),
    1: ((0, 1, 2), (1, 0, 2)),
    5: ((0, 1, 2), (1, 0, 2), (0, 2, 1), (2, 0, 1), (1, 2, 0), (2, 1, 0)),
}


def check_rotations(rotations: int) -> int:
    """Validate ``k`` and return the number of orientations ``k + 1``."""
    if rotations not in ORIENTATIONS:
        raise ValueError(f"rotations must be one of {sorted(ORIENTATIONS)}, got {rotations!r}")
    return rotations + 1


def orient(sizes: Tensor, rotations: int) -> Tensor:
    """All allowed orientations of items: ``[..., 3] -> [..., k+1, 3]``.

    Examples:
        >>> orient(torch.tensor([2, 3, 4]), 1)
        tensor([[2, 3, 4],
                [3, 2, 4]])
    """
    return sizes[..., _perms(rotations, sizes.device)]


@functools.lru_cache(maxsize=None)
def _perms(rotations: int, device: torch.device) -> Tensor:
    check_rotations(rotations)
    return torch.tensor(ORIENTATIONS[rotations], device=device)


def num_actions(bin_size: tuple[int, int, int], buffer_size: int, rotations: int) -> int:
    """Size of the flat action space ``b * (k+1) * W * L``."""
    return buffer_size * check_rotations(rotations) * bin_size[0] * bin_size[1]


def encode_action(
    slot: Tensor | int, orientation: Tensor | int, x: Tensor | int, y: Tensor | int,
    *, bin_size: tuple[int, int, int], rotations: int,
) -> Tensor | int:
    """Flat action index of (buffer slot, orientation, x, y).

    Examples:
        >>> encode_action(1, 1, 2, 3, bin_size=(10, 10, 10), rotations=1)
        323
    """
    W, L = bin_size[0], bin_size[1]
    return ((slot * check_rotations(rotations) + orientation) * W + x) * L + y


def decode_action(
    action: Tensor | int, *, bin_size: tuple[int, int, int], rotations: int
) -> tuple[Tensor | int, Tensor | int, Tensor | int, Tensor | int]:
    """Inverse of :func:`encode_action`: ``(slot, orientation, x, y)``.

    Examples:
        >>> decode_action(323, bin_size=(10, 10, 10), rotations=1)
        (1, 1, 2, 3)
    """
    W, L = bin_size[0], bin_size[1]
    k1 = check_rotations(rotations)
    y = action % L
    x = (action // L) % W
    o = (action // (L * W)) % k1
    slot = action // (L * W * k1)
    return slot, o, x, y


class PlacementStats(NamedTuple):
    """Per-candidate statistics, each ``[N, M, W, L]`` (M candidate sizes).

    Attributes:
        rest_height: z the item would rest at (max height under its footprint).
        supported: footprint cells at exactly ``rest_height``.
        corners: number of the 4 footprint corners at ``rest_height``.
        fits: inside the walls and under the ceiling (and a real item, w > 0).
    """

    rest_height: Tensor
    supported: Tensor
    corners: Tensor
    fits: Tensor


BIN_WINDOW_MAX_CELLS = 144  # 12x12: a 10x10 bin's patches, N=1024, M=6, are 61M entries


def _stats_torch(height_map: Tensor, sizes: Tensor, height: int,
                 bin_window: bool | None = None) -> PlacementStats:
    """Reference backend: footprint patches via ``unfold``; works on any device.

    The patch window is the largest footprint (read back from the sizes) on the CPU,
    and the bin's ``W x L`` elsewhere (``bin_window``; the same stats, no host sync)
    while the bin has at most :data:`BIN_WINDOW_MAX_CELLS` cells: the patches hold
    ``N*M*(W*L)**2`` entries, so a larger bin reads the largest footprint back instead.
    """
    N, W, L = height_map.shape
    w, l, h = sizes.unbind(-1)  # [N, M]
    if bin_window is None:
        bin_window = height_map.device.type != "cpu" and W * L <= BIN_WINDOW_MAX_CELLS
    if bin_window:
        pw, pl = W, L
    else:
        pw = max(int(w.max()), 1)
        pl = max(int(l.max()), 1)
    # cells past the walls read as taller than the bin, so nothing fits there
    padded = torch.nn.functional.pad(height_map, (0, pl - 1, 0, pw - 1), value=height + 1)
    patches = padded.unfold(1, pw, 1).unfold(2, pl, 1)[:, None]  # [N, 1, W, L, pw, pl]
    i = torch.arange(pw, device=sizes.device)
    j = torch.arange(pl, device=sizes.device)
    inside = (i[:, None] < w[..., None, None]) & (j < l[..., None, None])  # [N, M, pw, pl]
    inside = inside[:, :, None, None]
    rest = torch.where(inside, patches, -1).amax(dim=(-2, -1))  # [N, M, W, L]
    on_top = (patches == rest[..., None, None]) & inside
    supported = on_top.sum(dim=(-2, -1))
    wi = (w - 1).clamp(min=0, max=pw - 1)  # (the bin window: sides past a wall never fit)
    lj = (l - 1).clamp(min=0, max=pl - 1)
    corner_index = torch.stack([0 * wi, wi * pl, lj, wi * pl + lj], dim=-1)  # [N, M, 4]
    corner_index = corner_index[:, :, None, None].expand(-1, -1, W, L, -1)
    corners = on_top.flatten(-2).gather(-1, corner_index).sum(-1)
    xs = torch.arange(W, device=sizes.device)
    ys = torch.arange(L, device=sizes.device)
    in_walls = ((xs[:, None] + w[..., None, None] <= W) & (ys + l[..., None, None] <= L)
                & (w > 0)[..., None, None] & (l > 0)[..., None, None])  # [N, M, W, L]
    fits = in_walls & (rest + h[..., None, None] <= height)
    # past a wall or for an empty slot the statistics are defined as -1, 0, 0 (as numba)
    return PlacementStats(torch.where(in_walls, rest, -1), torch.where(in_walls, supported, 0),
                          torch.where(in_walls, corners, 0), fits)


def _stats_loop(hm, sizes, height, rest, supported, corners, fits):  # pragma: no cover - jitted
    """Compiled backend body: plain loops over (row, candidate, x, y, footprint)."""
    N, W, L = hm.shape
    M = sizes.shape[1]
    for n in _prange(N):
        for m in range(M):
            w = sizes[n, m, 0]
            l = sizes[n, m, 1]
            h = sizes[n, m, 2]
            for x in range(W):
                for y in range(L):
                    if w <= 0 or l <= 0 or x + w > W or y + l > L:
                        rest[n, m, x, y] = -1
                        supported[n, m, x, y] = 0
                        corners[n, m, x, y] = 0
                        fits[n, m, x, y] = False
                        continue
                    top = hm[n, x, y]
                    for i in range(x, x + w):
                        for j in range(y, y + l):
                            if hm[n, i, j] > top:
                                top = hm[n, i, j]
                    count = 0
                    for i in range(x, x + w):
                        for j in range(y, y + l):
                            if hm[n, i, j] == top:
                                count += 1
                    c = 0
                    if hm[n, x, y] == top:
                        c += 1
                    if hm[n, x + w - 1, y] == top:
                        c += 1
                    if hm[n, x, y + l - 1] == top:
                        c += 1
                    if hm[n, x + w - 1, y + l - 1] == top:
                        c += 1
                    rest[n, m, x, y] = top
                    supported[n, m, x, y] = count
                    corners[n, m, x, y] = c
                    fits[n, m, x, y] = top + h <= height


def _stable_loop(rule, supported, area, corners):  # pragma: no cover - jitted
    """The named rules of :mod:`rlpack.envs.rules` in compiled form (0 paper, 1 zhao2021, 2 full)."""
    if rule == 0:
        return ((100 * supported > 60 * area and corners == 4)
                or (100 * supported > 80 * area and corners >= 3)
                or 100 * supported > 95 * area)
    if rule == 1:
        return ((100 * supported > 50 * area and corners == 4)
                or (100 * supported > 85 * area and corners == 3)
                or 100 * supported > 95 * area)
    return supported == area


def _mask_loop(hm, sizes, height, rule, mask):  # pragma: no cover - jitted
    """Compiled feasibility for a named rule: statistics and rule fused, one pass."""
    N, W, L = hm.shape
    M = sizes.shape[1]
    for n in _prange(N):
        for m in range(M):
            w = sizes[n, m, 0]
            l = sizes[n, m, 1]
            h = sizes[n, m, 2]
            for x in range(W):
                for y in range(L):
                    mask[n, m, x, y] = False
                    if w <= 0 or l <= 0 or x + w > W or y + l > L:
                        continue
                    top = hm[n, x, y]
                    for i in range(x, x + w):
                        for j in range(y, y + l):
                            if hm[n, i, j] > top:
                                top = hm[n, i, j]
                    if top + h > height:
                        continue
                    if top == 0:
                        mask[n, m, x, y] = True
                        continue
                    count = 0
                    for i in range(x, x + w):
                        for j in range(y, y + l):
                            if hm[n, i, j] == top:
                                count += 1
                    c = ((hm[n, x, y] == top) + (hm[n, x + w - 1, y] == top)
                         + (hm[n, x, y + l - 1] == top) + (hm[n, x + w - 1, y + l - 1] == top))
                    mask[n, m, x, y] = _stable(rule, count, w * l, c)


def _window_scratch(W, L):  # pragma: no cover - jitted
    """Scratch of :func:`rlpack.envs.window._window_loop` for one ``[W, L]`` map."""
    n = max(W, L)
    ones = np.ones(n, dtype=np.int64)
    return (np.empty((W, L), dtype=np.int64), np.empty((W, L), dtype=np.int64), ones,
            np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
            np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
            np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64))


def _window_row(hm, w, l, top, count, s):  # pragma: no cover - jitted
    _window(hm, w, l, top, count, s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10])


def _mask_window_loop(hm, sizes, height, rule, mask):  # pragma: no cover - jitted
    """:func:`_mask_loop` with rest heights and support counts from the O(W*L) window."""
    N, W, L = hm.shape
    M = sizes.shape[1]
    for n in _prange(N):
        s = _window_scratch(W, L)
        top = np.empty((W, L), dtype=np.int64)
        count = np.empty((W, L), dtype=np.int64)
        for m in range(M):
            w = sizes[n, m, 0]
            l = sizes[n, m, 1]
            h = sizes[n, m, 2]
            mask[n, m] = False
            if w <= 0 or l <= 0 or w > W or l > L:
                continue
            _window_row(hm[n], w, l, top, count, s)
            for x in range(W - w + 1):
                for y in range(L - l + 1):
                    z = top[x, y]
                    if z + h > height:
                        continue
                    if z == 0:
                        mask[n, m, x, y] = True
                        continue
                    c = ((hm[n, x, y] == z) + (hm[n, x + w - 1, y] == z)
                         + (hm[n, x, y + l - 1] == z) + (hm[n, x + w - 1, y + l - 1] == z))
                    mask[n, m, x, y] = _stable(rule, count[x, y], w * l, c)


def _stats_window_loop(hm, sizes, height, rest, supported, corners, fits):  # pragma: no cover - jitted
    """:func:`_stats_loop` with rest heights and support counts from the O(W*L) window."""
    N, W, L = hm.shape
    M = sizes.shape[1]
    for n in _prange(N):
        s = _window_scratch(W, L)
        top = np.empty((W, L), dtype=np.int64)
        count = np.empty((W, L), dtype=np.int64)
        for m in range(M):
            w = sizes[n, m, 0]
            l = sizes[n, m, 1]
            h = sizes[n, m, 2]
            rest[n, m] = -1
            supported[n, m] = 0
            corners[n, m] = 0
            fits[n, m] = False
            if w <= 0 or l <= 0 or w > W or l > L:
                continue
            _window_row(hm[n], w, l, top, count, s)
            for x in range(W - w + 1):
                for y in range(L - l + 1):
                    z = top[x, y]
                    rest[n, m, x, y] = z
                    supported[n, m, x, y] = count[x, y]
                    corners[n, m, x, y] = ((hm[n, x, y] == z) + (hm[n, x + w - 1, y] == z)
                                           + (hm[n, x, y + l - 1] == z)
                                           + (hm[n, x + w - 1, y + l - 1] == z))
                    fits[n, m, x, y] = z + h <= height


#: named rules with a compiled form (others go through PlacementStats and the callable)
COMPILED_RULES = {"paper": 0, "zhao2021": 1, "full": 2}
PARALLEL_MIN_BATCH = 256  # below this, thread start-up costs more than it saves
#: footprints of at least this many cells go through the O(W*L) window kernels
#: (:mod:`rlpack.envs.window`); smaller ones read their cells directly (measured faster
#: there: every 10x10 item, sides 2..5, stays on the direct read)
WINDOW_MIN_AREA = 26

if _numba is not None:
    _prange = _numba.prange
    _stable = _numba.njit(cache=True, nogil=True)(_stable_loop)
    _stats_kernel = _numba.njit(cache=True, nogil=True)(_stats_loop)
    _stats_kernel_parallel = _numba.njit(cache=True, parallel=True, nogil=True)(_stats_loop)
    _mask_kernel = _numba.njit(cache=True, nogil=True)(_mask_loop)
    _mask_kernel_parallel = _numba.njit(cache=True, parallel=True, nogil=True)(_mask_loop)
    _window_scratch = _numba.njit(cache=True, nogil=True)(_window_scratch)
    _window_row = _numba.njit(cache=True, nogil=True)(_window_row)
    _mask_window_kernel = _numba.njit(cache=True, nogil=True)(_mask_window_loop)
    _mask_window_kernel_parallel = _numba.njit(cache=True, parallel=True, nogil=True)(_mask_window_loop)
    _stats_window_kernel = _numba.njit(cache=True, nogil=True)(_stats_window_loop)
    _stats_window_kernel_parallel = _numba.njit(cache=True, parallel=True, nogil=True)(_stats_window_loop)
else:  # pragma: no cover
    _prange = range
    _stable = _stable_loop
    _stats_kernel = _stats_kernel_parallel = _mask_kernel = _mask_kernel_parallel = None
    _mask_window_kernel = _mask_window_kernel_parallel = None
    _stats_window_kernel = _stats_window_kernel_parallel = None


def _kernel(sizes: Tensor, rows: int, plain, parallel, window, window_parallel, method: str):
    """The compiled kernel for a call: window (large footprints) or plain, parallel or not."""
    if method == "auto":
        method = "window" if int((sizes[..., 0] * sizes[..., 1]).max(initial=0)) >= WINDOW_MIN_AREA else "cells"
    if method not in ("window", "cells"):
        raise ValueError(f"method must be 'auto', 'window' or 'cells', got {method!r}")
    if method == "window":
        return window_parallel if rows >= PARALLEL_MIN_BATCH else window
    return parallel if rows >= PARALLEL_MIN_BATCH else plain


def _compiled_rule_id(rule: str | SupportRule) -> int | None:
    """The compiled id of a named rule (given by name or as the rules module's function)."""
    from .rules import RULES

    for name, fn in RULES.items():
        if rule == name or rule is fn:
            return COMPILED_RULES.get(name)
    return None


def _stats_numba(height_map: Tensor, sizes: Tensor, height: int, method: str = "auto") -> PlacementStats:
    N, W, L = height_map.shape
    M = sizes.shape[1]
    hm = height_map.contiguous().numpy()
    sz = sizes.contiguous().numpy()
    rest = torch.empty((N, M, W, L), dtype=torch.long)
    supported = torch.empty((N, M, W, L), dtype=torch.long)
    corners = torch.empty((N, M, W, L), dtype=torch.long)
    fits = torch.empty((N, M, W, L), dtype=torch.bool)
    kernel = _kernel(sz, N, _stats_kernel, _stats_kernel_parallel, _stats_window_kernel,
                     _stats_window_kernel_parallel, method)
    kernel(hm, sz, height, rest.numpy(), supported.numpy(), corners.numpy(), fits.numpy())
    return PlacementStats(rest, supported, corners, fits)


def numba_available() -> bool:
    """Whether the compiled backend can run here."""
    return _stats_kernel is not None


def placement_stats(
    height_map: Tensor, sizes: Tensor, height: int, backend: str = "auto", method: str = "auto"
) -> PlacementStats:
    """Statistics of placing each candidate size at every (x, y).

    Args:
        height_map: ``[N, W, L]`` int64.
        sizes: ``[N, M, 3]`` int64 candidate sizes (already oriented); zero = no item.
        height: the bin height ``H``.
        backend: ``"auto"``, ``"torch"`` or ``"numba"``.
        method: numba only: ``"cells"`` reads every footprint cell (``W*L*w*l`` per
            candidate), ``"window"`` the sliding window of :mod:`rlpack.envs.window`
            (``W*L``), ``"auto"`` the window once a footprint has
            :data:`WINDOW_MIN_AREA` cells. All give the same numbers.

    Returns:
        :class:`PlacementStats` of ``[N, M, W, L]`` tensors.
    """
    if backend == "auto":
        backend = "numba" if (height_map.device.type == "cpu" and numba_available()) else "torch"
    if backend == "numba":
        if not numba_available():
            raise RuntimeError("backend='numba' requested but numba is not installed")
        return _stats_numba(height_map.long(), sizes.long(), int(height), method)
    if backend == "torch":
        return _stats_torch(height_map.long(), sizes.long(), int(height))
    raise ValueError(f"backend must be 'auto', 'torch' or 'numba', got {backend!r}")


def feasible_from_stats(stats: PlacementStats, sizes: Tensor, rule: str | SupportRule) -> Tensor:
    """Apply a support rule to :class:`PlacementStats`: ``[N, M, W, L]`` bool."""
    area = (sizes[..., 0] * sizes[..., 1])[..., None, None]
    stable = get_rule(rule)(stats.supported, area, stats.corners) | (stats.rest_height == 0)
    return stats.fits & stable


def feasible_mask(
    height_map: Tensor, sizes: Tensor, height: int, rule: str | SupportRule = "paper",
    backend: str = "auto", method: str = "auto",
) -> Tensor:
    """Feasibility of every candidate size at every FLB position: ``[N, M, W, L]`` bool.

    Feasible = inside the walls, under the ceiling, and stable under ``rule``
    (or resting on the floor). ``method`` picks the numba kernel (see
    :func:`placement_stats`); the result never depends on it.
    """
    if backend == "auto":
        backend = "numba" if (height_map.device.type == "cpu" and numba_available()) else "torch"
    rule_id = _compiled_rule_id(rule) if backend == "numba" else None
    if rule_id is not None and numba_available():  # fused fast path, same result
        N, W, L = height_map.shape
        mask = torch.empty((N, sizes.shape[1], W, L), dtype=torch.bool)
        sz = sizes.long().contiguous().numpy()
        kernel = _kernel(sz, N, _mask_kernel, _mask_kernel_parallel, _mask_window_kernel,
                         _mask_window_kernel_parallel, method)
        kernel(height_map.long().contiguous().numpy(), sz, int(height), rule_id, mask.numpy())
        return mask
    stats = placement_stats(height_map, sizes, height, backend, method)
    return feasible_from_stats(stats, sizes, rule)


def footprint(size: Tensor, x: Tensor, y: Tensor, W: int, L: int) -> Tensor:
    """Boolean ``[N, W, L]`` footprint of boxes of ``size [N, 3]`` at FLB ``(x, y)``."""
    xs = torch.arange(W, device=size.device)
    ys = torch.arange(L, device=size.device)
    fx = (xs >= x[:, None]) & (xs < (x + size[:, 0])[:, None])
    fy = (ys >= y[:, None]) & (ys < (y + size[:, 1])[:, None])
    return fx[:, :, None] & fy[:, None, :]


def place(height_map: Tensor, size: Tensor, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """Drop boxes onto height maps (no feasibility check).

    Args:
        height_map: ``[N, W, L]``.
        size: ``[N, 3]`` placed (oriented) sizes.
        x, y: ``[N]`` FLB positions.

    Returns:
        ``(new_height_map, z)``: the updated maps and the rest heights ``[N]``.

    Examples:
        >>> hm = torch.zeros(1, 3, 3, dtype=torch.long)
        >>> new, z = place(hm, torch.tensor([[2, 1, 2]]), torch.tensor([1]), torch.tensor([0]))
        >>> new[0].tolist(), z.tolist()
        ([[0, 0, 0], [2, 0, 0], [2, 0, 0]], [0])
    """
    N, W, L = height_map.shape
    foot = footprint(size, x, y, W, L)
    z = torch.where(foot, height_map, 0).flatten(1).amax(1)
    new = torch.where(foot, (z + size[:, 2])[:, None, None], height_map)
    return new, z
