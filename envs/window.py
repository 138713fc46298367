"""Sliding-window maximum with counts on a height map, in O(W*L) per footprint.

The feasibility of a ``w x l`` footprint at FLB ``(x, y)`` needs the rest height
``z = max(hm[x:x+w, y:y+l])`` and how many of those cells reach ``z``. Read cell by
cell that is ``W*L*w*l`` work per item orientation: fine at 10x10, about 100 times
more at 32x32 with items scaled to the bin. The pair ``(max, count of the max)`` is
an associative combination (the larger max wins; equal maxima add their counts), so

* the window is separable: first along ``y`` (window ``l``), then along ``x`` over
  those results (window ``w``): ``W*L*(w + l)``;
* each 1-D pass uses the van Herk / Gil-Werman scheme: prefix and suffix
  combinations inside blocks of the window's length, then one combination of two
  disjoint pieces per output: about three combinations a cell whatever the window.

So the statistics of one footprint cost ``O(W*L)``: this is what makes 32x32 to
100x100 bins affordable. :mod:`rlpack.envs.core` uses it for large footprints and
the tests prove it equal to the cell-by-cell reference.

Examples:
    >>> import numpy as np
    >>> hm = np.array([[0, 2, 2], [1, 2, 0]], dtype=np.int64)
    >>> top, count = window_max_count(hm, 2, 2)
    >>> top.tolist(), count.tolist()
    ([[2, 2, 0], [0, 0, 0]], [[2, 3, 0], [0, 0, 0]])
"""

from __future__ import annotations

import numpy as np

try:
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _numba = None

__all__ = ["window_max_count"]


def _slide_loop(values, counts, n, k, out_v, out_c, pv, pc, sv, sc):  # pragma: no cover - jitted
    """1-D window ``k`` over ``values[:n]`` (with ``counts``): ``out[i]`` for ``i <= n - k``.

    ``pv, pc`` / ``sv, sc`` are scratch of length ``>= n`` (prefix / suffix
    combinations inside blocks ``[j*k, j*k + k - 1]``).
    """
    r = 0  # position inside the block (no modulo in the loop)
    for i in range(n):
        v = values[i]
        c = counts[i]
        if r:
            p = pv[i - 1]
            if p > v:
                v = p
                c = pc[i - 1]
            elif p == v:
                c += pc[i - 1]
        pv[i] = v
        pc[i] = c
        r += 1
        if r == k:
            r = 0
    end = (n // k) * k - 1  # the last block end at or before n - 1
    for i in range(n - 1, -1, -1):
        v = values[i]
        c = counts[i]
        if i == end:
            end -= k
        elif i + 1 < n:
            p = sv[i + 1]
            if p > v:
                v = p
                c = sc[i + 1]
            elif p == v:
                c += sc[i + 1]
        sv[i] = v
        sc[i] = c
    r = 0
    for i in range(n - k + 1):
        v = sv[i]  # i .. the end of its block (the whole window when i starts a block)
        c = sc[i]
        if r:  # plus the start of the next block .. i + k - 1
            p = pv[i + k - 1]
            if p > v:
                v = p
                c = pc[i + k - 1]
            elif p == v:
                c += pc[i + k - 1]
        out_v[i] = v
        out_c[i] = c
        r += 1
        if r == k:
            r = 0


def _window_loop(hm, w, l, top, count, rv, rc, ones, pv, pc, sv, sc, col_v, col_c, out_v, out_c):  # pragma: no cover - jitted
    """``top[x, y], count[x, y]`` of the ``w x l`` window at FLB ``(x, y)``, for
    ``x <= W - w, y <= L - l`` (other entries are left as they are).

    Scratch: ``rv, rc`` ``[W, L]``; ``ones, pv, pc, sv, sc, col_v, col_c, out_v,
    out_c`` of length ``>= max(W, L)``.
    """
    W, L = hm.shape
    for x in range(W):  # along y: rv[x, y] = max(hm[x, y:y+l]), rc = how many reach it
        _slide(hm[x], ones, L, l, rv[x], rc[x], pv, pc, sv, sc)
    for y in range(L - l + 1):  # along x over those rows
        for x in range(W):
            col_v[x] = rv[x, y]
            col_c[x] = rc[x, y]
        _slide(col_v, col_c, W, w, out_v, out_c, pv, pc, sv, sc)
        for x in range(W - w + 1):
            top[x, y] = out_v[x]
            count[x, y] = out_c[x]


def _window_py(hm: np.ndarray, w: int, l: int) -> tuple[np.ndarray, np.ndarray]:
    W, L = hm.shape
    n = max(W, L)
    top = np.zeros((W, L), dtype=np.int64)
    count = np.zeros((W, L), dtype=np.int64)
    scratch = [np.empty(n, dtype=np.int64) for _ in range(8)]
    _window(hm, w, l, top, count, np.empty((W, L), np.int64), np.empty((W, L), np.int64),
            np.ones(n, dtype=np.int64), *scratch)
    return top, count


# Not cached on disk: this file is importable both as rlpack.envs.window and (by a doctest
# run from the repo root) as envs.window, and a cache written under one name breaks the
# other. The cached kernels of rlpack.envs.core that call these hold their own copy.
if _numba is not None:
    _slide = _numba.njit(nogil=True)(_slide_loop)
    _window = _numba.njit(nogil=True)(_window_loop)
else:  # pragma: no cover
    _slide = _slide_loop
    _window = _window_loop


def window_max_count(hm: np.ndarray, w: int, l: int) -> tuple[np.ndarray, np.ndarray]:
    """Max and count of the max of every ``w x l`` window of one height map.

    Args:
        hm: ``[W, L]`` int64 height map.
        w, l: window (footprint) size, ``1 <= w <= W``, ``1 <= l <= L``.

    Returns:
        ``(top, count)``, each ``[W, L]`` int64: entry ``(x, y)`` for the window with
        FLB ``(x, y)``; 0 where the window passes a wall.

    Raises:
        ValueError: a window that is empty or larger than the map.
    """
    W, L = hm.shape
    if not (1 <= w <= W and 1 <= l <= L):
        raise ValueError(f"window {w}x{l} must be non-empty and inside the {W}x{L} map")
    return _window_py(np.ascontiguousarray(hm, dtype=np.int64), int(w), int(l))
