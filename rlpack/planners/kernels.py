"""The compiled search: the whole MCTS of every tree (select, env step, rollout, backward) in numba.

This is the fast path for heuristic rollouts and heuristic priors; it does
exactly what the batched torch search in :mod:`rlpack.planners.mcts` does, one
tree per thread-parallel loop iteration, on the same tree arrays
(:mod:`rlpack.planners.tree`) and the same pre-drawn hidden items, so both
give the same trees (the tests check it). It re-implements the env's
transition (:meth:`rlpack.envs.PackingEnv._step`) and mask for the named
support rules, and the heuristics listed in :data:`HEURISTIC_IDS` (the same
ranking as :mod:`rlpack.heuristics`).

Run with ``NUMBA_DISABLE_JIT=1`` and it is plain (slow) Python, which the tests
use on tiny configurations.

Examples:
    >>> RULE_IDS["paper"], HEURISTIC_IDS["first-fit"]
    (0, 0)
"""

from __future__ import annotations

import math

import numpy as np

# the compiled named rules live with the env (one copy); importing core also picks
# numba's threading layer for the process
from rlpack.envs.core import COMPILED_RULES, _stable

try:
    import numba as _numba
except ImportError:  # pragma: no cover - numba is a dependency
    _numba = None

#: support rules the kernels know, by the names of :mod:`rlpack.envs.rules`
RULE_IDS = COMPILED_RULES
#: rollout / prior heuristics the kernels know (names as :data:`rlpack.heuristics.HEURISTICS`)
HEURISTIC_IDS = {"first-fit": 0, "heightmap-min": 1}


def _jit(fn=None, parallel: bool = False):
    if _numba is None:  # pragma: no cover
        return fn
    return _numba.njit(cache=True, nogil=True, parallel=parallel)(fn)


if _numba is not None:
    _prange = _numba.prange
else:  # pragma: no cover
    _prange = range


def available() -> bool:
    """Whether the compiled search can run (numba imports)."""
    return _numba is not None



# -------------------------------------------------------------------------- the world
def _item_at(p, visible, r, hidden_from, draws, s, types, out):
    """Write the size of stream position ``p`` of simulation ``s`` into ``out``; return nonzero."""
    T = visible.shape[1]
    if p < hidden_from:
        if p < T:
            out[0] = visible[r, p, 0]
            out[1] = visible[r, p, 1]
            out[2] = visible[r, p, 2]
        else:
            out[0] = 0
            out[1] = 0
            out[2] = 0
    else:
        j = p - hidden_from
        if j < draws.shape[2] and draws[r, s, j] >= 0:
            t = draws[r, s, j]
            out[0] = types[t, 0]
            out[1] = types[t, 1]
            out[2] = types[t, 2]
        else:
            out[0] = 0
            out[1] = 0
            out[2] = 0
    return out[0] != 0 or out[1] != 0 or out[2] != 0


_item_at = _jit(_item_at)


def _rest(hm, x, y, w, l):
    top = hm[x, y]
    for i in range(x, x + w):
        for j in range(y, y + l):
            if hm[i, j] > top:
                top = hm[i, j]
    return top


_rest = _jit(_rest)


def _support(hm, x, y, w, l, top):
    count = 0
    for i in range(x, x + w):
        for j in range(y, y + l):
            if hm[i, j] == top:
                count += 1
    c = 0
    if hm[x, y] == top:
        c += 1
    if hm[x + w - 1, y] == top:
        c += 1
    if hm[x, y + l - 1] == top:
        c += 1
    if hm[x + w - 1, y + l - 1] == top:
        c += 1
    return count, c


_support = _jit(_support)


def _footprint_sum(hm, x, y, w, l):
    total = 0
    for i in range(x, x + w):
        for j in range(y, y + l):
            total += hm[i, j]
    return total


_footprint_sum = _jit(_footprint_sum)


def _key(heuristic, hm, x, y, w, l, h, z, H):
    """Ranking key of a candidate (lower is better); ties go to the lower flat action."""
    W, L = hm.shape
    if heuristic == 1:  # heightmap-min: growth, then z, x, y
        growth = w * l * (z + h) - _footprint_sum(hm, x, y, w, l)
        return ((growth * (H + 1) + z) * W + x) * L + y
    return (z * W + x) * L + y  # first-fit: z, then x, then y


_key = _jit(_key)


def _scan(hm, buf, perms, H, rule, heuristic, mask, want_mask, rowmax, rowcnt):
    """Feasible placements of the buffered items and the heuristic's choice.

    With ``want_mask`` the full flat ``mask`` is written and the count of feasible
    actions returned (rest heights and support counts by a separable sliding max,
    using the ``[W, L]`` scratch arrays ``rowmax`` and ``rowcnt``); without, only
    the heuristic's action is searched: for
    first-fit a candidate whose corners already rest higher than the best so far is
    skipped before its footprint is read. Returns ``(action, count)``; action -1
    when nothing is feasible (count is 0 unless ``want_mask``).
    """
    W, L = hm.shape
    b = buf.shape[0]
    k1 = perms.shape[0]
    best_key = np.int64(-1)
    best = -1
    count = 0
    for slot in range(b):
        for o in range(k1):
            m = slot * k1 + o
            w = buf[slot, perms[o, 0]]
            l = buf[slot, perms[o, 1]]
            h = buf[slot, perms[o, 2]]
            base = m * W * L
            if want_mask:
                for a in range(base, base + W * L):
                    mask[a] = False
            if w <= 0 or l <= 0 or h <= 0 or w > W or l > L:
                continue
            if want_mask:  # rowmax[x, y] = max(hm[x, y:y+l]), rowcnt = how many cells reach it
                for x in range(W):
                    for y in range(L - l + 1):
                        top = hm[x, y]
                        n = 1
                        for j in range(y + 1, y + l):
                            if hm[x, j] > top:
                                top = hm[x, j]
                                n = 1
                            elif hm[x, j] == top:
                                n += 1
                        rowmax[x, y] = top
                        rowcnt[x, y] = n
            for x in range(W - w + 1):
                for y in range(L - l + 1):
                    sup = -1
                    if want_mask:
                        z = rowmax[x, y]
                        sup = rowcnt[x, y]
                        for i in range(x + 1, x + w):
                            if rowmax[i, y] > z:
                                z = rowmax[i, y]
                                sup = rowcnt[i, y]
                            elif rowmax[i, y] == z:
                                sup += rowcnt[i, y]
                    else:
                        if heuristic == 0 and best >= 0:
                            low = max(max(hm[x, y], hm[x + w - 1, y]),
                                      max(hm[x, y + l - 1], hm[x + w - 1, y + l - 1]))
                            if (low * W + x) * L + y >= best_key:
                                continue
                        z = _rest(hm, x, y, w, l)
                    if z + h > H:
                        continue
                    key = _key(heuristic, hm, x, y, w, l, h, z, H)
                    if not want_mask and best >= 0 and key >= best_key:
                        continue
                    if z > 0:
                        if sup < 0:
                            sup, cor = _support(hm, x, y, w, l, z)
                        else:
                            cor = ((hm[x, y] == z) + (hm[x + w - 1, y] == z)
                                   + (hm[x, y + l - 1] == z) + (hm[x + w - 1, y + l - 1] == z))
                        if not _stable(rule, sup, w * l, cor):
                            continue
                    a = base + x * L + y
                    count += 1
                    if want_mask:
                        mask[a] = True
                    if best < 0 or key < best_key:
                        best_key = key
                        best = a
    return best, count


_scan = _jit(_scan)


def _place(hm, buf, perms, action, W, L):
    """Put the item of ``action`` into the bin; return its volume and the freed slot."""
    k1 = perms.shape[0]
    y = action % L
    x = (action // L) % W
    o = (action // (L * W)) % k1
    slot = action // (L * W * k1)
    w = buf[slot, perms[o, 0]]
    l = buf[slot, perms[o, 1]]
    h = buf[slot, perms[o, 2]]
    z = _rest(hm, x, y, w, l)
    for i in range(x, x + w):
        for j in range(y, y + l):
            hm[i, j] = z + h
    return w * l * h, slot


_place = _jit(_place)


def _refill(buf, slot, cursor, visible, r, hidden_from, draws, s, types, item):
    """The next stream item takes the freed slot; return the new cursor."""
    if _item_at(cursor, visible, r, hidden_from, draws, s, types, item):
        buf[slot, 0] = item[0]
        buf[slot, 1] = item[1]
        buf[slot, 2] = item[2]
        return cursor + 1
    buf[slot, 0] = 0
    buf[slot, 1] = 0
    buf[slot, 2] = 0
    return cursor


_refill = _jit(_refill)


def _play(hm, buf, cursor, volume, first, perms, H, rule, heuristic, visible, r, hidden_from,
          draws, s, types, item, scratch, rowmax, rowcnt):
    """Roll out with the heuristic from a live state whose first action is ``first``; final volume."""
    W, L = hm.shape
    action = first
    while action >= 0:
        v, slot = _place(hm, buf, perms, action, W, L)
        volume += v
        cursor = _refill(buf, slot, cursor, visible, r, hidden_from, draws, s, types, item)
        action, _ = _scan(hm, buf, perms, H, rule, heuristic, scratch, False, rowmax, rowcnt)
    return volume


_play = _jit(_play)


# ------------------------------------------------------------------------ the kernels
def _rollout_kernel(hm0, buf0, cursor0, volume0, visible, hidden_from, draws, sim, types, perms, H,
                    rule, heuristic, out_volume, out_first):
    """Heuristic rollouts of every row from its state, on draws ``[:, sim]``."""
    R = hm0.shape[0]
    A = perms.shape[0] * buf0.shape[1] * hm0.shape[1] * hm0.shape[2]
    for r in _prange(R):
        hm = hm0[r].copy()
        buf = buf0[r].copy()
        item = np.zeros(3, dtype=np.int64)
        scratch = np.zeros(A, dtype=np.bool_)
        rowmax = np.zeros((hm0.shape[1], hm0.shape[2]), dtype=np.int64)
        rowcnt = np.zeros((hm0.shape[1], hm0.shape[2]), dtype=np.int64)
        first, _ = _scan(hm, buf, perms, H, rule, heuristic, scratch, False, rowmax, rowcnt)
        out_first[r] = first
        out_volume[r] = _play(hm, buf, cursor0[r], volume0[r], first, perms, H, rule, heuristic,
                              visible, r, hidden_from[r], draws, sim, types, item, scratch, rowmax,
                              rowcnt)


def _search_kernel(hm0, buf0, cursor0, volume0, mask0, visible, hidden_from, draws, types, perms,
                   H, rule, heuristic, base_volume, bin_volume, c_puct, heuristic_prior, cache_masks,
                   paired, root_first, paired_volume,
                   node_visits, node_values, parents, action_from_parent, children_index,
                   children_prior, children_visits, children_rewards):
    """``S`` simulations in each of the ``R`` trees (root prior already set); trees run in parallel.

    With ``cache_masks`` (oracle streams: a node's state is always the same) each
    node's action mask is kept from its expansion instead of being recomputed.
    With ``paired`` every simulation scores against the baseline's rollout on its
    own stream (the heuristic from the root, whose first action is ``root_first``)
    instead of ``base_volume``; ``paired_volume`` sums those baseline volumes.
    """
    R, W, L = hm0.shape
    S = node_visits.shape[1] - 1
    A = children_index.shape[2]
    for r in _prange(R):
        hm = np.empty((W, L), dtype=np.int64)
        buf = np.empty_like(buf0[r])
        mask = np.empty(A, dtype=np.bool_)
        scratch = np.zeros(A, dtype=np.bool_)
        item = np.zeros(3, dtype=np.int64)
        rowmax = np.zeros((W, L), dtype=np.int64)
        rowcnt = np.zeros((W, L), dtype=np.int64)
        node_mask = np.zeros((S + 1 if cache_masks else 1, A), dtype=np.bool_)
        node_count = np.zeros(S + 1, dtype=np.int64)
        for s in range(S):
            base = base_volume[r]
            if paired:  # the baseline on this simulation's stream
                hm[:, :] = hm0[r]
                buf[:, :] = buf0[r]
                base = _play(hm, buf, cursor0[r], volume0[r], root_first[r], perms, H, rule,
                             heuristic, visible, r, hidden_from[r], draws, s + 1, types, item,
                             scratch, rowmax, rowcnt)
                paired_volume[r] += base
            hm[:, :] = hm0[r]
            buf[:, :] = buf0[r]
            mask[:] = mask0[r]
            cursor = cursor0[r]
            volume = volume0[r]
            node = 0
            leaf = 0
            final = volume
            while True:
                # PUCT over the actions feasible in this simulation's state
                sq = math.sqrt(float(node_visits[r, node]))
                best = -np.inf
                action = -1
                for a in range(A):
                    if not mask[a]:
                        continue
                    c = children_index[r, node, a]
                    q = node_values[r, c] if c >= 0 else 0.0
                    u = q + c_puct * children_prior[r, node, a] * sq / (1.0 + children_visits[r, node, a])
                    if u > best:
                        best = u
                        action = a
                v, slot = _place(hm, buf, perms, action, W, L)
                volume += v
                cursor = _refill(buf, slot, cursor, visible, r, hidden_from[r], draws, s + 1, types, item)
                child = children_index[r, node, action]
                if child >= 0 and cache_masks:  # a known state: its mask is stored
                    count = node_count[child]
                    mask[:] = node_mask[child]
                else:
                    first, count = _scan(hm, buf, perms, H, rule, heuristic, mask, True, rowmax, rowcnt)
                if child < 0:  # expand the new node s + 1 and evaluate it
                    new = s + 1
                    if cache_masks:
                        node_mask[new] = mask
                        node_count[new] = count
                    for a in range(A):
                        children_index[r, new, a] = -1
                        children_visits[r, new, a] = 0
                        children_rewards[r, new, a] = 0.0
                        children_prior[r, new, a] = 0.0
                    children_index[r, node, action] = new
                    parents[r, new] = node
                    action_from_parent[r, new] = action
                    children_rewards[r, node, action] = v * 10.0 / bin_volume
                    leaf = new
                    if count > 0:
                        share = (1.0 - heuristic_prior) / count
                        for a in range(A):
                            children_prior[r, new, a] = share if mask[a] else 0.0
                        children_prior[r, new, first] += heuristic_prior
                        final = _play(hm, buf, cursor, volume, first, perms, H, rule, heuristic,
                                      visible, r, hidden_from[r], draws, s + 1, types, item, scratch,
                                      rowmax, rowcnt)
                    else:
                        final = volume
                    break
                node = child
                if count == 0:  # this simulation's state is terminal
                    leaf = child
                    final = volume
                    break
            # backward
            g = (final - base) / bin_volume
            x = leaf
            while x >= 0:
                n = node_visits[r, x]
                node_values[r, x] = (node_values[r, x] * n + g) / (n + 1)
                node_visits[r, x] = n + 1
                p = parents[r, x]
                if p >= 0:
                    children_visits[r, p, action_from_parent[r, x]] += 1
                x = p


rollout_kernel = _jit(_rollout_kernel, parallel=True)
search_kernel = _jit(_search_kernel, parallel=True)
