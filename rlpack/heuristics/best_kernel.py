"""``best``'s two-stage ranking compiled: one numba pass per row, no per-op overhead.

:meth:`rlpack.heuristics.best.BestScore.ranked_candidates` built from torch ops costs
~100 small ops a call, most of a rollout step when a search or an RL batch asks it for a
few states at a time. :func:`ranked_candidates_numba` computes the same thing, per row:
the stage-1 score of every feasible action (rest height, trapped gap, contact, volume,
flushness; in float32 in the torch path's order, so the numbers are the same bit for
bit), its ``top_k`` smallest, and for each the stage-2 terms on the height map it would
leave (capacity, wells, buffer fit). ``tests/test_heuristics.py`` checks it equals the
torch path on random states of every buffer size and rotation count.

Examples:
    >>> import torch
    >>> from rlpack.envs import PackingEnv
    >>> from rlpack.heuristics.best import BestScore
    >>> env = PackingEnv(batch_size=3, buffer_size=2, rotations=1, seed=0)
    >>> td = env.reset()
    >>> fast = BestScore.from_env(env).ranked_candidates(td)
    >>> slow = BestScore.from_env(env, backend="torch").ranked_candidates(td)
    >>> bool(torch.equal(fast[0], slow[0]) and torch.equal(fast[1], slow[1]))
    True
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from rlpack.envs.core import check_rotations
from rlpack.envs.rules import SupportRule, get_rule
from rlpack.heuristics.lookahead import _column_max, _lowest, capacity_types, rule_table

try:
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

__all__ = ["ranked_candidates_numba", "available"]


def _stage1(hm, sizes, mask, tie, height, w1, out):  # pragma: no cover - jitted
    """Stage-1 score (float32, the torch path's order) plus ``tie``, ``inf`` where masked."""
    W, L = hm.shape
    M = sizes.shape[0]
    WL = W * L
    f32 = np.float32
    max_volume = 0
    for m in range(M):
        max_volume = max(max_volume, sizes[m, 0] * sizes[m, 1] * sizes[m, 2])
    max_volume = max(max_volume, 1)
    for m in range(M):
        w, l, h = sizes[m, 0], sizes[m, 1], sizes[m, 2]
        area = w * l
        surface = max(2 * (w * l + w * h + l * h), 1)
        perimeter = max(2 * (w + l), 1)
        for x in range(W):
            for y in range(L):
                a = m * WL + x * L + y
                if not mask[a]:
                    out[a] = np.inf
                    continue
                z = 0
                total = 0
                for i in range(x, x + w):
                    for j in range(y, y + l):
                        v = hm[i, j]
                        total += v
                        if v > z:
                            z = v
                supported = 0
                for i in range(x, x + w):
                    for j in range(y, y + l):
                        if hm[i, j] == z:
                            supported += 1
                top = z + h
                side = 0
                flush = 0
                for j in range(y, y + l):  # the two x faces
                    for i in (x - 1, x + w):
                        v = height if (i < 0 or i >= W) else hm[i, j]
                        side += max(min(v, top) - z, 0)
                        flush += v == top
                for i in range(x, x + w):  # the two y faces
                    for j in (y - 1, y + l):
                        v = height if (j < 0 or j >= L) else hm[i, j]
                        side += max(min(v, top) - z, 0)
                        flush += v == top
                s = f32(w1[0]) * f32(z) / f32(height)
                if w1[1] != 0:
                    s = s + f32(w1[1]) * f32(area * z - total) / f32(WL)
                if w1[2] != 0:
                    s = s - f32(w1[2]) * f32(supported + side) / f32(surface)
                if w1[3] != 0:
                    s = s - f32(w1[3]) * f32(area * h) / f32(max_volume)
                if w1[4] != 0:
                    s = s - f32(w1[4]) * f32(flush) / f32(perimeter)
                out[a] = np.float64(s) + tie[a]


def _rank_loop(hm, sizes, mask, tie, height, k1, K, w1, w2, table, footprints, enough,
               pair_footprint, pair_height, incidence, widest, candidates,
               value):  # pragma: no cover - jitted
    """Per row: stage 1 over every action, its ``K`` best, stage 2 on each (see the module)."""
    N, W, L = hm.shape
    A = mask.shape[1]
    M = sizes.shape[1]
    WL = W * L
    b = M // k1
    F = footprints.shape[0]
    U, T = incidence.shape
    f32 = np.float32
    for n in _prange(N):
        score = np.empty(A, dtype=np.float64)
        _stage1(hm[n], sizes[n], mask[n], tie, height, w1, score)
        # the K smallest, ascending (ties: lower index first); unfilled slots stay inf
        taken = np.zeros(A, dtype=np.bool_)
        for c in range(K):
            pick = -1
            for a in range(A):
                if not taken[a] and (pick < 0 or score[a] < score[pick]):
                    pick = a
            taken[pick] = True
            candidates[n, c] = pick
            value[n, c] = score[pick]
        if K <= 1 or (w2[0] == 0 and w2[1] == 0 and w2[2] == 0):
            continue
        after = np.empty((W, L), dtype=hm.dtype)
        cmax = np.empty((widest + 1, W, L), dtype=hm.dtype)
        rest = np.empty(F, dtype=np.int64)
        pair_fits = np.empty(U, dtype=np.bool_)
        for c in range(K):
            if not np.isfinite(value[n, c]):
                continue
            a = candidates[n, c]
            m, x, y = a // WL, (a % WL) // L, a % L
            slot = m // k1
            w, l, h = sizes[n, m, 0], sizes[n, m, 1], sizes[n, m, 2]
            after[:, :] = hm[n]
            z = 0
            for i in range(x, x + w):
                for j in range(y, y + l):
                    z = max(z, hm[n, i, j])
            for i in range(x, x + w):
                for j in range(y, y + l):
                    after[i, j] = z + h
            if w2[0] != 0 or (w2[2] != 0 and b > 1):
                _column_max(after, widest, cmax)
            v = value[n, c]
            if w2[0] != 0:  # capacity: the item types that still fit somewhere
                for p in range(F):
                    rest[p] = _lowest(after, cmax, footprints[p, 0], footprints[p, 1], height, table,
                                      enough[p])
                for u in range(U):
                    pair_fits[u] = height - rest[pair_footprint[u]] >= pair_height[u]
                fitting = 0
                for t in range(T):
                    for u in range(U):
                        if incidence[u, t] and pair_fits[u]:
                            fitting += 1
                            break
                v = v - w2[0] * np.float64(f32(fitting) / f32(T))
            if w2[1] != 0:  # wells: cells below both neighbours along x or y (walls = height)
                wells = 0
                for i in range(W):
                    for j in range(L):
                        left = height if i == 0 else after[i - 1, j]
                        right = height if i == W - 1 else after[i + 1, j]
                        front = height if j == 0 else after[i, j - 1]
                        back = height if j == L - 1 else after[i, j + 1]
                        cell = after[i, j]
                        wells += max(max(min(left, right) - cell, 0), max(min(front, back) - cell, 0))
                v = v + np.float64(f32(w2[1]) * f32(wells) / f32(WL))
            if w2[2] != 0 and b > 1:  # buffer fit: the other buffered items that still fit
                others = 0
                fit = 0
                for s in range(b):
                    first = s * k1
                    if s == slot or (sizes[n, first, 0] == 0 and sizes[n, first, 1] == 0
                                     and sizes[n, first, 2] == 0):
                        continue
                    others += 1
                    for o in range(k1):
                        q = first + o
                        low = _lowest(after, cmax, sizes[n, q, 0], sizes[n, q, 1], height, table,
                                      height - sizes[n, q, 2])
                        if height - low >= sizes[n, q, 2]:
                            fit += 1
                            break
                v = v - w2[2] * np.float64(f32(fit) / f32(max(others, 1)))
            value[n, c] = v


PARALLEL_MIN_ROWS = 64  # below this, thread start-up costs more than it saves

if _numba is not None:
    _prange = _numba.prange
    _stage1 = _numba.njit(cache=True, nogil=True)(_stage1)
    _rank_kernel = _numba.njit(cache=True, nogil=True)(_rank_loop)
    _rank_kernel_parallel = _numba.njit(cache=True, nogil=True, parallel=True)(_rank_loop)
else:  # pragma: no cover
    _prange = range
    _rank_kernel = _rank_kernel_parallel = None


def available() -> bool:
    """Whether the compiled ranking can run here (numba installed)."""
    return _rank_kernel is not None


@lru_cache(maxsize=32)
def _lookahead_arrays(rule: SupportRule, cells: int, height: int, lo: int, hi: int, rotations: int,
                      sides: int | None) -> tuple[np.ndarray, ...]:
    """Stage 2's fixed inputs, built once per setting: the rule table, the capacity's
    footprints, how low each needs looking (``height`` minus its tallest item type: a lower
    rest changes no answer) and its (footprint, height) pairs and their incidence in types."""
    footprints, pair_footprint, pair_height, incidence = capacity_types(lo, hi, rotations, sides)
    tallest = torch.zeros(len(footprints), dtype=torch.long).scatter_reduce(
        0, pair_footprint.long(), pair_height.long(), "amax")
    return tuple(t.contiguous().numpy() for t in (
        rule_table(rule, cells), footprints.long(), int(height) - tallest, pair_footprint.long(),
        pair_height.long(), incidence.bool()))


def ranked_candidates_numba(height_map: Tensor, sizes: Tensor, mask: Tensor, tie: Tensor,
                            height: int, rotations: int, top_k: int,
                            stage1_weights: Sequence[float], stage2_weights: Sequence[float],
                            rule: str | SupportRule, size_range: Sequence[int],
                            capacity_sides: int | None) -> tuple[Tensor, Tensor]:
    """Stage 1's ``top_k`` candidates and their two-stage scores, compiled (CPU tensors).

    Args:
        height_map: ``[N, W, L]`` int64.
        sizes: ``[N, M, 3]`` int64 oriented buffer (``M = b * (k+1)``, the action layout).
        mask: ``[N, A]`` bool feasible actions.
        tie: ``[A]`` float64, the tie-break term added to stage 1.
        height: bin height ``H``.
        rotations: ``k``, for both the buffer's orientations and the capacity's item types
            (as :class:`~rlpack.heuristics.best.BestScore` uses one ``rotations``).
        top_k: candidates kept for stage 2 (at most ``A``).
        stage1_weights: ``(z, gap, contact, volume, flush)``.
        stage2_weights: ``(capacity, wells, buffer_fit)``.
        rule: the support rule (name or callable).
        size_range: ``(lo, hi)`` item sides the capacity counts.
        capacity_sides: at most this many sides per axis
            (:func:`rlpack.heuristics.lookahead.capacity_types`).

    Returns:
        ``(candidates, value)``, ``[N, K]`` int64 and float64, as
        :meth:`~rlpack.heuristics.best.BestScore.ranked_candidates`.
    """
    if _rank_kernel is None:
        raise RuntimeError("the compiled best ranking needs numba, which is not installed")
    hm = height_map.long().contiguous()
    N, W, L = hm.shape
    A = mask.shape[-1]
    K = min(int(top_k), A)
    k1 = check_rotations(int(rotations))
    table, footprints, enough, pair_footprint, pair_height, incidence = _lookahead_arrays(
        get_rule(rule), W * L, int(height), int(size_range[0]), int(size_range[1]), int(rotations),
        capacity_sides)
    widest = min(max(int(footprints[:, 0].max()), int(sizes[..., 0].max()), 1), W)
    candidates = torch.empty((N, K), dtype=torch.long)
    value = torch.empty((N, K), dtype=torch.float64)
    kernel = _rank_kernel_parallel if N >= PARALLEL_MIN_ROWS else _rank_kernel
    kernel(hm.numpy(), sizes.long().contiguous().numpy(), mask.bool().contiguous().numpy(),
           tie.double().contiguous().numpy(), int(height), k1, K,
           np.asarray(stage1_weights, dtype=np.float64), np.asarray(stage2_weights, dtype=np.float64),
           table, footprints, enough, pair_footprint, pair_height, incidence, widest,
           candidates.numpy(), value.numpy())
    return candidates, value
