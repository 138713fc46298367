"""Room left for future items: the lowest stable rest height of every footprint on a height map.

A one-step lookahead for heuristics: after a candidate placement, which item
sizes could still be placed somewhere? For each footprint ``(w, l)`` the lowest
``z`` at which a ``w x l`` box rests stably (under the env's support rule) gives
the tallest item of that footprint that still fits: ``H - z``. :func:`capacity`
turns this into the fraction of the item types of a size range that still fit.

The rule enters as a lookup table ``table[area, supported, corners]`` computed
once from any rule callable (see :mod:`rlpack.envs.rules`), so the compiled
kernel works for every rule set.

Examples:
    >>> import torch
    >>> hm = torch.zeros(2, 10, 10, dtype=torch.long)
    >>> hm[1] = 8                      # nearly full bin: only 2-high items still fit
    >>> capacity(hm, 10, "paper").tolist()
    [1.0, 0.25]
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as _np
import torch
from torch import Tensor

from rlpack.envs import core
from rlpack.envs.rules import SupportRule, get_rule

try:
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

__all__ = ["capacity", "capacity_types", "lowest_stable_rest", "rule_table"]


def rule_table(rule: str | SupportRule, max_area: int) -> Tensor:
    """``table[area, supported, corners]``: the rule's verdict for every combination.

    Examples:
        >>> t = rule_table("paper", 25)
        >>> bool(t[10, 7, 4]), bool(t[10, 6, 4])
        (True, False)
    """
    return _rule_table(get_rule(rule), int(max_area)).clone()


@lru_cache(maxsize=32)
def _rule_table(rule: SupportRule, max_area: int) -> Tensor:
    a = torch.arange(max_area + 1)[:, None, None]
    s = torch.arange(max_area + 1)[None, :, None]
    c = torch.arange(5)[None, None, :]
    a, s, c = torch.broadcast_tensors(a, s, c)
    return rule(s, a, c).bool().contiguous()



def _column_max(hm, widest, cmax):  # pragma: no cover - jitted
    """``cmax[w, x, y]``: the max of ``hm[x .. x + w - 1, y]`` for every width up to ``widest``."""
    W, L = hm.shape
    for x in range(W):
        for y in range(L):
            cmax[1, x, y] = hm[x, y]
    for w in range(2, widest + 1):
        for x in range(W - w + 1):
            for y in range(L):
                cmax[w, x, y] = max(cmax[w - 1, x, y], hm[x + w - 1, y])


def _lowest(hm, cmax, w, l, height, table, enough):  # pragma: no cover - jitted
    """Lowest stable rest height of a ``w x l`` footprint on one map ``hm`` (``height + 1``:
    nowhere), the search stopped at the first stable rest ``<= enough`` (0: the lowest;
    a caller that only asks whether an item of height ``height - enough`` fits passes that).

    A window's top is the max over its ``l`` columns of ``cmax[w]`` (:func:`_column_max`),
    so a position costs ``l`` reads rather than ``w * l``; positions no lower than the best
    so far are skipped before their support is counted.
    """
    W, L = hm.shape
    if w <= 0 or l <= 0 or w > W or l > L:
        return height + 1
    best = height + 1
    for x in range(W - w + 1):
        for y in range(L - l + 1):
            top = 0
            for j in range(y, y + l):
                if cmax[w, x, j] > top:
                    top = cmax[w, x, j]
            if top >= best:
                continue
            if top > 0:
                count = 0
                for i in range(x, x + w):
                    for j in range(y, y + l):
                        if hm[i, j] == top:
                            count += 1
                c = ((hm[x, y] == top) + (hm[x + w - 1, y] == top)
                     + (hm[x, y + l - 1] == top) + (hm[x + w - 1, y + l - 1] == top))
                if not table[w * l, count, c]:
                    continue
            best = top
            if best <= enough:
                return best
    return best


def _lowest_loop(hm, footprints, height, table, out):  # pragma: no cover - jitted
    """Compiled body: per map and footprint, :func:`_lowest` (the lowest rest over stable
    positions), the column maxima built once per map for every width."""
    B, W, L = hm.shape
    P = footprints.shape[0]
    widest = 1
    for p in range(P):
        if footprints[p, 0] > widest:
            widest = footprints[p, 0]
    for b in _prange(B):
        cmax = _np.empty((widest + 1, W, L), dtype=hm.dtype)
        _column_max(hm[b], widest, cmax)
        for p in range(P):
            out[b, p] = _lowest(hm[b], cmax, footprints[p, 0], footprints[p, 1], height, table, 0)


if _numba is not None:
    _prange = _numba.prange
    _column_max = _numba.njit(cache=True, nogil=True)(_column_max)
    _lowest = _numba.njit(cache=True, nogil=True)(_lowest)
    _lowest_kernel = _numba.njit(cache=True, nogil=True)(_lowest_loop)
else:  # pragma: no cover
    _prange = range
    _lowest_kernel = None


def lowest_stable_rest(height_maps: Tensor, footprints: Tensor, height: int,
                       rule: str | SupportRule = "paper", backend: str = "auto") -> Tensor:
    """Lowest stable rest height of each footprint on each map (``height + 1``: nowhere).

    Args:
        height_maps: ``[B, W, L]`` int64.
        footprints: ``[P, 2]`` int64 ``(w, l)``.
        height: bin height ``H``.
        rule: support rule name or callable.
        backend: ``"auto"`` (numba on CPU), ``"numba"`` or ``"torch"``.

    Returns:
        ``[B, P]`` int64.

    Examples:
        >>> hm = torch.zeros(1, 4, 4, dtype=torch.long)
        >>> hm[0, :2] = 3
        >>> lowest_stable_rest(hm, torch.tensor([[2, 4], [4, 4]]), 4).tolist()  # 5: nowhere
        [[0, 5]]
    """
    hm = height_maps.long()
    footprints = footprints.long().reshape(-1, 2)
    B, W, L = hm.shape
    if backend == "auto":
        backend = "numba" if (hm.device.type == "cpu" and _lowest_kernel is not None) else "torch"
    if backend == "numba":
        if _lowest_kernel is None:
            raise RuntimeError("backend='numba' requested but numba is not installed")
        ok = (footprints[:, 0] <= W) & (footprints[:, 1] <= L) & (footprints > 0).all(1)
        out = torch.full((B, len(footprints)), height + 1, dtype=torch.long)
        if ok.any():
            fp = footprints[ok].contiguous()
            table = _rule_table(get_rule(rule), int((fp[:, 0] * fp[:, 1]).max()))
            res = torch.empty((B, len(fp)), dtype=torch.long)
            _lowest_kernel(hm.contiguous().numpy(), fp.numpy(), int(height), table.numpy(),
                           res.numpy())
            out[:, ok] = res
        return out
    if backend != "torch":
        raise ValueError(f"backend must be 'auto', 'torch' or 'numba', got {backend!r}")
    sizes = torch.cat([footprints, torch.ones_like(footprints[:, :1])], 1)
    sizes = sizes[None].expand(B, -1, -1).to(hm.device)
    stats = core.placement_stats(hm, sizes, 10 ** 9, "torch")
    area = (sizes[..., 0] * sizes[..., 1])[..., None, None]
    stable = get_rule(rule)(stats.supported, area, stats.corners) | (stats.rest_height == 0)
    rest = torch.where(stable & stats.fits, stats.rest_height, height + 1)
    return rest.flatten(2).amin(2).clamp(max=height + 1)


def capacity(height_maps: Tensor, height: int, rule: str | SupportRule = "paper",
             size_range: Sequence[int] = (2, 5), rotations: int = 0,
             backend: str = "auto", sides: int | None = None) -> Tensor:
    """Fraction of the item types ``{lo..hi}^3`` that still have a stable placement.

    An item type ``(w, l, h)`` fits if, for one of its allowed orientations (see
    :data:`rlpack.envs.core.ORIENTATIONS`), its footprint rests stably somewhere at a
    ``z`` with ``z + h <= H``.

    Args:
        height_maps: ``[B, W, L]`` int64.
        height: bin height ``H``.
        rule: support rule name or callable.
        size_range: ``(lo, hi)`` item side range.
        rotations: ``k``; orientations an item may take.
        backend: see :func:`lowest_stable_rest`.
        sides: count at most this many side lengths per axis, evenly spaced from
            ``lo`` to ``hi`` (rounded): large bins' wide ranges stay cheap, and
            ``(2, 5)`` with ``sides=4`` is every type. ``None``: every side.

    Returns:
        ``[B]`` float32 in [0, 1].
    """
    footprints, pair_footprint, pair_height, incidence = capacity_types(
        int(size_range[0]), int(size_range[1]), int(rotations), sides)
    rest = lowest_stable_rest(height_maps, footprints, height, rule, backend)  # [B, F]
    dev = rest.device
    # (footprint, height) pairs that fit, then a type fits if one of its orientations does
    pair_fits = (height - rest[:, pair_footprint.to(dev)]) >= pair_height.to(dev)  # [B, U]
    fits = (pair_fits.float() @ incidence.to(dev)) > 0  # [B, T]
    return fits.float().mean(-1)


@lru_cache(maxsize=16)
def capacity_types(lo: int, hi: int, rotations: int, count: int | None = None
                   ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The item types ``{lo..hi}^3`` (at most ``count`` sides per axis) as (footprint, height) pairs.

    Returns the distinct footprints ``[F, 2]``, for each distinct oriented (footprint,
    height) pair its footprint index ``[U]`` and height ``[U]``, and the ``[U, T]``
    incidence of pairs in types (a type fits if any of its pairs does).
    """
    sides = torch.arange(lo, hi + 1)
    if count is not None and len(sides) > count:
        sides = torch.linspace(lo, hi, int(count), dtype=torch.float64).round().long().unique()
    oriented = core.orient(torch.cartesian_prod(sides, sides, sides), rotations)  # [T, k+1, 3]
    T = oriented.shape[0]
    footprints, which = torch.unique(oriented[..., :2].reshape(-1, 2), dim=0, return_inverse=True)
    keys = torch.stack([which, oriented[..., 2].reshape(-1)], -1)  # [T*(k+1), 2]
    pairs, pair_of = torch.unique(keys, dim=0, return_inverse=True)
    incidence = torch.zeros(len(pairs), T)
    incidence[pair_of, torch.arange(T).repeat_interleave(oriented.shape[1])] = 1.0
    return footprints, pairs[:, 0], pairs[:, 1], incidence
