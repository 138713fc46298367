"""Item models: what the planner assumes about the items the robot cannot see yet.

In the real task the robot sees the buffered items and ``n`` lookahead items;
everything later in the stream is unknown. A planner that is not an oracle
replaces those hidden items by draws from an :class:`ItemModel`, fresh for
every simulation. The default is uniform over the item types of a size range
(for ``(2, 5)``: the 64 types of ``{2..5}^3``, as the RS generator draws);
:meth:`ItemModel.empirical` counts type frequencies in a *training* set the
user names (never the sequences being evaluated). Both draw items i.i.d.;
:class:`SequenceTails` continues a training sequence instead, from the volume the
robot has seen, so a simulated future keeps the generator's order (CUT-1 sorts
items by height in the bin) and its end (a CUT sequence fills the bin exactly).

Draws are kept as type indices (``int16``), so a search of ``N`` trees and
``S`` simulations holds ``[N, S + 1, M]`` small integers, not item triples.

Examples:
    >>> import torch
    >>> model = ItemModel.uniform((2, 5))
    >>> model.types.shape
    torch.Size([64, 3])
    >>> draws = model.sample((2, 3, 4), generator=torch.Generator().manual_seed(0))
    >>> draws.shape, bool((draws >= 0).all() and (draws < 64).all())
    (torch.Size([2, 3, 4]), True)
"""

from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor


class ItemModel:
    """A distribution over item types ``(w, l, h)``.

    Args:
        types: ``[K, 3]`` int64 positive item sizes, distinct.
        probs: ``[K]`` non-negative weights (normalised here); uniform if None.
        name: a label for results tables ("uniform(2,5)", "empirical:<source>").
    """

    def __init__(self, types: Tensor, probs: Tensor | None = None, name: str = "custom"):
        types = torch.as_tensor(types, dtype=torch.long)
        if types.dim() != 2 or types.shape[1] != 3 or types.shape[0] == 0:
            raise ValueError(f"types must be a non-empty [K, 3] tensor, got shape {tuple(types.shape)}")
        if (types <= 0).any():
            raise ValueError("item types must have positive sizes")
        if types.shape[0] > torch.iinfo(torch.int16).max:
            raise ValueError(f"at most 32767 item types are supported, got {types.shape[0]}")
        if probs is None:
            probs = torch.ones(types.shape[0], dtype=torch.float64)
        probs = torch.as_tensor(probs, dtype=torch.float64)
        if probs.shape != (types.shape[0],) or (probs < 0).any() or probs.sum() <= 0:
            raise ValueError("probs must be [K] non-negative weights with a positive sum")
        self.types = types
        self.probs = probs / probs.sum()
        self.name = name
        self._types_on: dict[torch.device, Tensor] = {}  # copies of types on other devices

    @classmethod
    def uniform(cls, size_range: Sequence[int] = (2, 5)) -> "ItemModel":
        """Uniform over every type with each side in ``size_range`` (inclusive).

        Examples:
            >>> ItemModel.uniform((2, 3)).types.shape
            torch.Size([8, 3])
        """
        lo, hi = int(size_range[0]), int(size_range[1])
        if not 1 <= lo <= hi:
            raise ValueError(f"size_range must be (min, max) with 1 <= min <= max, got {tuple(size_range)}")
        sides = range(lo, hi + 1)
        types = torch.tensor(list(itertools.product(sides, sides, sides)), dtype=torch.long)
        return cls(types, name=f"uniform({lo},{hi})")

    @classmethod
    def empirical(cls, sequences: Sequence[Tensor] | Tensor, name: str = "training set") -> "ItemModel":
        """Type frequencies counted in a training set of sequences (zero rows ignored).

        Examples:
            >>> m = ItemModel.empirical([torch.tensor([[2, 2, 2], [2, 2, 2], [3, 2, 2]])])
            >>> m.types.tolist(), m.probs.tolist()
            ([[2, 2, 2], [3, 2, 2]], [0.6666666666666666, 0.3333333333333333])
        """
        items = [torch.as_tensor(s, dtype=torch.long).reshape(-1, 3) for s in sequences]
        flat = torch.cat(items) if items else torch.zeros(0, 3, dtype=torch.long)
        flat = flat[flat.ne(0).any(-1)]
        if flat.shape[0] == 0:
            raise ValueError("empirical item model: the training set holds no items")
        types, counts = torch.unique(flat, dim=0, return_counts=True)
        return cls(types, counts.double(), name=f"empirical:{name}")

    @property
    def min_volume(self) -> int:
        """Volume of the smallest type with non-zero probability."""
        return int(self.types[self.probs > 0].prod(-1).min())

    def sample(self, shape: Sequence[int], generator: torch.Generator | None = None) -> Tensor:
        """Type indices of ``shape``, ``int16``, i.i.d. from :attr:`probs`."""
        count = 1
        for s in shape:
            count *= int(s)
        K = self.types.shape[0]
        if bool((self.probs == self.probs[0]).all()):  # uniform: the fast path
            return torch.randint(0, K, tuple(int(s) for s in shape), generator=generator,
                                 dtype=torch.int16)
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        idx = np.random.default_rng(seed).choice(K, size=count, p=self.probs.numpy())
        return torch.from_numpy(idx.astype(np.int16)).reshape(tuple(int(s) for s in shape))

    def sample_hidden(self, shape: Sequence[int], seen_volume: Tensor,
                      generator: torch.Generator | None = None) -> Tensor:
        """Type indices ``[R, S, M]`` of the hidden items of ``S`` simulations of ``R`` trees.

        ``seen_volume`` ``[R]`` is the volume of every item the robot has seen in each
        tree's stream (packed, buffered and in the lookahead). I.i.d. models ignore it.
        """
        return self.sample(shape, generator=generator)

    def sizes(self, draws: Tensor) -> Tensor:
        """Item sizes of type indices: ``[...] -> [..., 3]`` int64 (index -1 -> zeros)."""
        draws = draws.long()
        types = self.types
        if draws.device != types.device:  # one copy per device, not one per call
            if draws.device not in self._types_on:
                self._types_on[draws.device] = types.to(draws.device)
            types = self._types_on[draws.device]
        out = types[draws.clamp(min=0)]
        return torch.where((draws >= 0)[..., None], out, 0)


class SequenceTails(ItemModel):
    """Hidden items that continue a training sequence, not i.i.d. draws.

    Each simulation picks one of ``sequences`` at random and takes its items from the
    position where that sequence's cumulative volume is nearest to the volume the robot
    has seen (:meth:`sample_hidden`); past the sequence's end there are no items
    (index -1), as in a real stream. Only the volume seen is used, which the robot
    knows, so the planner stays non-oracle. :meth:`sample` (i.i.d. by the sequences'
    type frequencies, as :meth:`ItemModel.empirical`) serves callers without it.

    Args:
        sequences: training sequences ``[T_i, 3]`` (zero rows ignored), never the
            sequences being evaluated.
        name: a label for results tables.

    Examples:
        >>> tails = SequenceTails([torch.tensor([[2, 2, 2], [3, 3, 3], [2, 2, 2]])])
        >>> draws = tails.sample_hidden((1, 2, 3), torch.tensor([8]))  # one item seen
        >>> tails.sizes(draws[0, 0]).tolist()
        [[3, 3, 3], [2, 2, 2], [0, 0, 0]]
    """

    def __init__(self, sequences: Sequence[Tensor] | Tensor, name: str = "training sequences"):
        items = [torch.as_tensor(s, dtype=torch.long).reshape(-1, 3) for s in sequences]
        items = [s[s.ne(0).any(-1)] for s in items]
        items = [s for s in items if s.shape[0]]
        base = ItemModel.empirical(items, name=name)
        super().__init__(base.types, base.probs, name=f"tails:{name}")
        padded = torch.nn.utils.rnn.pad_sequence(items, batch_first=True)  # [B, T, 3], 0 = ended
        volume = padded.prod(-1)
        # volume before each position; constant past a sequence's end
        self.prefix = torch.cat([torch.zeros(len(items), 1, dtype=torch.long), volume.cumsum(-1)], -1)
        K = int(self.types.max()) + 1
        codes = _type_code(self.types, K)  # ascending: torch.unique sorted the types
        index = torch.searchsorted(codes, _type_code(padded, K).reshape(-1)).reshape(volume.shape)
        self.bank = torch.where(volume > 0, index, -1).to(torch.int16)  # type index per position

    def sample_hidden(self, shape: Sequence[int], seen_volume: Tensor,
                      generator: torch.Generator | None = None) -> Tensor:
        R, S, M = (int(v) for v in shape)
        B, T = self.bank.shape
        pick = torch.randint(0, B, (R, S), generator=generator)
        prefix = self.prefix[pick]  # [R, S, T + 1]
        seen = seen_volume.long().cpu().reshape(R, 1, 1).expand(R, S, 1).contiguous()
        after = torch.searchsorted(prefix, seen).clamp(max=T)  # first prefix >= seen
        before = (after - 1).clamp(min=0)
        nearer_before = (seen - prefix.gather(-1, before)) < (prefix.gather(-1, after) - seen)
        start = torch.where(nearer_before, before, after)  # [R, S, 1]
        pos = start + torch.arange(M)  # [R, S, M]
        draws = self.bank[pick].gather(-1, pos.clamp(max=T - 1))
        return torch.where(pos < T, draws, torch.full_like(draws, -1))


def _type_code(sizes: Tensor, base: int) -> Tensor:
    """One integer per item size ``[..., 3] -> [...]``, ordered as the sizes lexicographically."""
    return (sizes[..., 0] * base + sizes[..., 1]) * base + sizes[..., 2]


def seen_volume(root: TensorDictBase) -> Tensor:
    """``[R]`` volume of every item the robot has seen: packed, buffered, in the lookahead."""
    volume = root.get("packed_volume").long() + root.get("buffer").long().prod(-1).sum(-1)
    if "lookahead" in root.keys():
        volume = volume + root.get("lookahead").long().prod(-1).sum(-1)
    return volume


def hidden_count(bin_size: Sequence[int], packed_volume: Tensor, model: ItemModel, extra: int = 1) -> int:
    """How many hidden items a simulation can consume at most: enough to fill any row's free space.

    Examples:
        >>> hidden_count((4, 4, 4), torch.tensor([0, 32]), ItemModel.uniform((2, 2)))
        9
    """
    W, L, H = (int(s) for s in bin_size)
    free = W * L * H - int(packed_volume.min()) if packed_volume.numel() else W * L * H
    return max(free // model.min_volume, 0) + int(extra)


def visible_sequence(lookahead: Tensor | None, cursor: Tensor, length: int) -> Tensor:
    """A sequence tensor holding only what the robot can see: the lookahead at ``cursor``.

    Positions before ``cursor`` (items already in the bin or buffer) and from
    ``cursor + n`` on (hidden) are zero. The planner builds simulated streams
    from this and the item model, so in non-oracle mode it never reads the
    env's ``sequence`` key.

    Args:
        lookahead: ``[N, n, 3]`` visible items after the buffer, or None (n = 0).
        cursor: ``[N]`` index of the next item to enter.
        length: the sequence length ``T`` to build (``>= max(cursor) + n``).

    Examples:
        >>> visible_sequence(torch.tensor([[[2, 3, 4]]]), torch.tensor([1]), 3).tolist()
        [[[0, 0, 0], [2, 3, 4], [0, 0, 0]]]
    """
    N = cursor.shape[0]
    out = torch.zeros(N, length, 3, dtype=torch.long, device=cursor.device)
    if lookahead is not None and lookahead.shape[1] > 0:
        n = lookahead.shape[1]
        pos = cursor[:, None] + torch.arange(n, device=cursor.device)  # [N, n]
        ok = pos < length
        rows = torch.arange(N, device=cursor.device)[:, None].expand(N, n)
        out[rows[ok], pos[ok]] = lookahead.long()[ok]
    return out


def simulated_sequence(visible: Tensor, hidden_from: Tensor, draws: Tensor, model: ItemModel,
                       length: int | None = None) -> Tensor:
    """The stream of one simulation: visible items, then the drawn hidden items.

    Args:
        visible: ``[N, T, 3]`` real items where the robot may look (oracle: the whole
            sequence; otherwise :func:`visible_sequence`).
        hidden_from: ``[N]`` first hidden position (``cursor + n``; oracle: ``T``).
        draws: ``[N, M]`` type indices of the hidden items at positions
            ``hidden_from .. hidden_from + M - 1`` (-1 = no item).
        model: maps type indices to sizes.
        length: ``T'`` when the caller knows it (it saves reading ``max(hidden_from)``
            back from the device once per simulation).

    Returns:
        ``[N, T', 3]`` with ``T' = max(T, max(hidden_from) + M)``.

    Examples:
        >>> m = ItemModel(torch.tensor([[1, 1, 1], [2, 2, 2]]))
        >>> vis = torch.tensor([[[5, 5, 5], [0, 0, 0]]])
        >>> simulated_sequence(vis, torch.tensor([1]), torch.tensor([[1, 0]]), m).tolist()
        [[[5, 5, 5], [2, 2, 2], [1, 1, 1]]]
    """
    N, T = visible.shape[:2]
    M = draws.shape[1]
    if length is None:
        length = max(T, int(hidden_from.max()) + M) if N else T
    out = torch.zeros(N, length, 3, dtype=torch.long, device=visible.device)
    out[:, :T] = visible
    pos = torch.arange(length, device=visible.device)
    j = pos[None, :] - hidden_from[:, None]  # [N, T'] index into draws
    hidden = (j >= 0) & (j < M)
    if M == 0:
        return torch.where((j >= 0)[..., None], 0, out)
    idx = draws.long().gather(1, j.clamp(0, M - 1))
    sizes = model.sizes(torch.where(hidden, idx, -1))
    return torch.where((j >= 0)[..., None], sizes, out)
