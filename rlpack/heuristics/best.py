"""``best``: this project's own two-stage weighted score with a one-step lookahead."""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rlpack.data.generators import resolve_size_range
from rlpack.envs import core
from rlpack.envs.rules import SupportRule
from rlpack.heuristics import best_kernel
from rlpack.heuristics.base import Heuristic
from rlpack.heuristics.features import PlacementFeatures
from rlpack.heuristics.lookahead import capacity, lowest_stable_rest

__all__ = ["BestScore"]


class BestScore(Heuristic):
    """``best``: this project's two-stage score: a weighted greedy score, then a one-step lookahead.

    Stage 1 scores every feasible (item, orientation, position), lower is better:

        ``z * z/H + gap * gap/(W*L) - contact * contact/surface - volume * volume/max_volume
        - flush * flush/perimeter``

    (weight names in :attr:`default_weights`) where ``z`` is the rest height, ``gap``
    the empty space trapped under the item, ``contact`` the area touching the floor,
    walls and boxes (as in :class:`BoundaryRule`), ``surface`` the item's surface area,
    ``max_volume`` the largest buffered item (so with a buffer larger items are
    preferred) and ``flush`` the neighbouring cells level with the item's top.

    Stage 2 takes the ``top_k`` best of stage 1, builds the height map each would leave,
    and adds

        ``- capacity * capacity + wells * wells/(W*L) - buffer_fit * buffer_fit``

    where ``capacity`` is the fraction of the item types of ``size_range`` that would
    still have a stable placement (:func:`rlpack.heuristics.lookahead.capacity`),
    ``wells`` the volume of 1-cell-wide wells (cells lower than both neighbours along x
    or y: no item is that narrow), and ``buffer_fit`` the fraction of the other
    buffered items that would still fit. It reads only the height map and the buffer;
    the size range is the data's known item range. Ties go to the lower flat index.
    The default weights were tuned on generated sequences, not on the test files.

    Args:
        weights: overrides of :attr:`default_weights` (unknown names are an error).
        top_k: candidates kept for stage 2.
        size_range: ``(min, max)`` item side the capacity counts (cells or fractions of
            the bin, :func:`rlpack.data.resolve_size_range`); ``None``: the generators'
            default for this bin, ``(2, 5)`` at 10. The capacity counts at most
            :attr:`capacity_sides` evenly spaced sides per axis (all of ``2..5``).
        fused: on the CPU with numba, run both stages in one compiled pass per row
            (:mod:`rlpack.heuristics.best_kernel`; the same numbers). ``False`` builds
            them from batched ops (the reference path, on any device).
    """

    name = "best"
    capacity_sides = 4  # side lengths per axis the capacity counts (scale-free: 2..5 at 10)
    default_weights = {"z": 1.0, "gap": 1.0, "contact": 1.0, "volume": 0.5, "flush": 0.5,
                       "capacity": 5.0, "wells": 1.0, "buffer_fit": 5.0}

    def __init__(self, bin_size: Sequence[int] = (10, 10, 10), rotations: int = 0,
                 backend: str = "auto", rules: str | SupportRule = "paper",
                 weights: dict[str, float] | None = None, top_k: int = 16,
                 size_range: Sequence[int] | Sequence[float] | None = None, fused: bool = True):
        super().__init__(bin_size, rotations, backend, rules)
        self.fused = bool(fused)
        unknown = set(weights or {}) - set(self.default_weights)
        if unknown:
            raise ValueError(f"unknown weights {sorted(unknown)}; known: {sorted(self.default_weights)}")
        self.weights = {**self.default_weights, **{k: float(v) for k, v in (weights or {}).items()}}
        if int(top_k) < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k!r}")
        self.top_k = int(top_k)
        self.size_range = resolve_size_range(size_range, self.bin_size)

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        """Stage 1 only (the greedy score), with deepest-bottom-left tie-breaks."""
        return [self.greedy_score(f), f.z, f.x, f.y]

    def greedy_score(self, f: PlacementFeatures) -> Tensor:
        """The stage-1 score of every candidate, ``[N, M, W, L]`` float64."""
        wt = self.weights
        W, L, H = self.bin_size
        w, l, h = f.w, f.l, f.h
        score = wt["z"] * f.z / H
        if wt["gap"]:
            score = score + wt["gap"] * f.gap / (W * L)
        if wt["contact"]:
            surface = (2 * (w * l + w * h + l * h)).clamp(min=1)
            score = score - wt["contact"] * f.contact / surface
        if wt["volume"]:
            score = score - wt["volume"] * f.volume / f.volume.amax(dim=1, keepdim=True).clamp(min=1)
        if wt["flush"]:
            score = score - wt["flush"] * f.flush / (2 * (w + l)).clamp(min=1)
        return score.double()

    def ranked_candidates(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Stage 1's ``top_k`` candidates and their two-stage scores (lower is better).

        On the CPU with numba (``backend`` ``"auto"`` or ``"numba"``, ``fused``) both stages
        run in one compiled pass per row (:mod:`rlpack.heuristics.best_kernel`, the same
        numbers); otherwise they are built from batched ops (with the backend's kernels).

        Returns:
            ``(candidates, value)``: ``[N, K]`` flat actions (stage 1's order) and their
            ``[N, K]`` float64 scores; infeasible candidates (fewer than ``K`` feasible
            actions) score ``inf``.
        """
        hm = tensordict.get("height_map")
        mask = tensordict.get("action_mask")
        N, W, L = hm.shape
        H = self.bin_size[2]
        wt = self.weights
        f = self._features(tensordict)
        if self._compiled(hm):
            return best_kernel.ranked_candidates_numba(
                hm, f.sizes, mask, _tie_break(mask.shape[-1], hm.device), H, self.rotations,
                self.top_k, [wt[k] for k in ("z", "gap", "contact", "volume", "flush")],
                [wt[k] for k in ("capacity", "wells", "buffer_fit")], self.rules, self.size_range,
                self.capacity_sides)
        score = torch.broadcast_to(self.greedy_score(f), (N, f.sizes.shape[1], W, L)).flatten(1)
        score = score + _tie_break(score.shape[1], score.device)
        score = score.masked_fill(~mask, float("inf"))
        K = min(self.top_k, score.shape[1])
        best = score.topk(K, dim=1, largest=False)  # sorted, ascending
        candidates, value = best.indices, best.values
        if K > 1 and (wt["capacity"] or wt["wells"] or wt["buffer_fit"]):
            after, slot = self._after(hm, f, candidates)  # [N * K, W, L], [N, K]
            if wt["capacity"]:
                cap = capacity(after, H, self.rules, self.size_range, self.rotations, self.backend,
                               sides=self.capacity_sides)
                value = value - wt["capacity"] * cap.view(N, K).double()
            if wt["wells"]:
                value = value + wt["wells"] * _well_volume(after, H).view(N, K) / (W * L)
            if wt["buffer_fit"] and tensordict.get("buffer").shape[1] > 1:
                fit = self._buffer_fit(after, tensordict.get("buffer"), slot)
                value = value - wt["buffer_fit"] * fit
        return candidates, value

    def _compiled(self, height_map: Tensor) -> bool:
        """Whether :meth:`ranked_candidates` runs compiled (numba, CPU) for this backend."""
        if not self.fused or self.backend == "torch" or height_map.device.type != "cpu":
            return False
        if self.backend == "numba" and not best_kernel.available():
            raise RuntimeError("backend='numba' requested but numba is not installed")
        return best_kernel.available()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        candidates, value = self.ranked_candidates(tensordict)
        pick = value.argmin(dim=1, keepdim=True)
        tensordict.set("action", candidates.gather(1, pick).squeeze(1))
        return tensordict

    def preference(self, tensordict: TensorDictBase) -> Tensor:
        """``[N, A]`` in [0, 1]: how high each action ranks under the two-stage score.

        The ``K = top_k`` candidates get ``(K - rank) / K`` (1 for the pick, ``1/K`` for
        the K-th), every other action 0: scale-free input planes for a network that
        should see what this heuristic would do (``NetConfig(score_planes="best")``).

        Examples:
            >>> from rlpack.envs import PackingEnv
            >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2))
            >>> td = env.reset()
            >>> h = BestScore.from_env(env, top_k=4)
            >>> p = h.preference(td)
            >>> bool((p.argmax(1) == h(td.clone()).get("action")).all()), sorted(set(p[0].tolist()))[-2:]
            (True, [0.75, 1.0])
        """
        candidates, value = self.ranked_candidates(tensordict)
        N, K = candidates.shape
        rank = value.argsort(dim=1, stable=True).argsort(dim=1)  # 0 = the pick
        weight = ((K - rank) / K).float().masked_fill(~torch.isfinite(value), 0.0)
        out = torch.zeros(N, tensordict.get("action_mask").shape[-1], device=candidates.device)
        return out.scatter_(1, candidates, weight)

    def _after(self, hm: Tensor, f: PlacementFeatures, actions: Tensor) -> tuple[Tensor, Tensor]:
        """Height maps after each of the ``[N, K]`` flat actions (``[N * K, W, L]``), and their slots."""
        N, W, L = hm.shape
        K = actions.shape[1]
        slot, o, x, y = core.decode_action(actions, bin_size=self.bin_size, rotations=self.rotations)
        m = slot * f.num_orientations + o
        size = f.sizes.gather(1, m[..., None].expand(-1, -1, 3))
        maps = hm[:, None].expand(N, K, W, L).reshape(N * K, W, L)
        after, _ = core.place(maps, size.reshape(-1, 3), x.reshape(-1), y.reshape(-1))
        return after, slot

    def _buffer_fit(self, after: Tensor, buffer: Tensor, slot: Tensor) -> Tensor:
        """``[N, K]``: fraction of the other buffered items that still fit after each candidate."""
        N, K = slot.shape
        H = self.bin_size[2]
        oriented = core.orient(buffer.long(), self.rotations)  # [N, b, k+1, 3]
        footprints, which = torch.unique(oriented[..., :2].reshape(-1, 2), dim=0, return_inverse=True)
        rest = lowest_stable_rest(after, footprints, H, self.rules, self.backend).view(N, K, -1)
        which = which.view(N, 1, *oriented.shape[1:3]).expand(N, K, -1, -1)  # [N, K, b, k+1]
        room = H - rest.gather(2, which.flatten(2)).view(which.shape)
        fits = (room >= oriented[:, None, ..., 2]).any(-1)  # [N, K, b]
        b = buffer.shape[1]
        other = buffer.ne(0).any(-1)[:, None, :] & (torch.arange(b, device=slot.device) != slot[..., None])
        count = other.sum(-1).clamp(min=1)
        return ((fits & other).sum(-1) / count).double()


@lru_cache(maxsize=32)
def _tie_break(actions: int, device: torch.device) -> Tensor:
    """``[A]``: a tiny index term that makes equal stage-1 scores distinct, so the top-k
    set is deterministic (float32, as first written, then float64). Cached: callers add it,
    never write into it."""
    return (1e-9 * torch.arange(actions, device=device) / actions).double()


def _well_volume(height_maps: Tensor, height: int) -> Tensor:
    """Volume of 1-cell-wide wells: per cell, how far it sits below both x (or y) neighbours.

    Walls count as the bin height. ``[B, W, L] -> [B]`` int64.

    Examples:
        >>> _well_volume(torch.tensor([[[3, 0, 3], [3, 3, 3], [3, 3, 3]]]), 3).tolist()
        [3]
    """
    padded = torch.nn.functional.pad(height_maps.long(), (1, 1, 1, 1), value=int(height))
    cell = padded[:, 1:-1, 1:-1]
    along_x = (torch.minimum(padded[:, :-2, 1:-1], padded[:, 2:, 1:-1]) - cell).clamp(min=0)
    along_y = (torch.minimum(padded[:, 1:-1, :-2], padded[:, 1:-1, 2:]) - cell).clamp(min=0)
    return torch.maximum(along_x, along_y).flatten(1).sum(1)
