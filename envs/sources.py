"""Item sources: where the env's sequences come from (a fixed set, or a generator).

A source hands out padded sequences by number: ``take(count)`` returns the
next ``count`` unused sequences as ``[count, T, 3]`` int64 (zero rows = no
item) and their ids. A fixed set wraps around; a generator goes on forever,
sequence ``i`` being a pure function of ``(seed, i)``.

Examples:
    >>> src = SequenceSource([[[2, 2, 2], [3, 3, 3]], [[5, 5, 5]]], bin_size=(10, 10, 10))
    >>> seqs, ids = src.take(3)
    >>> seqs.shape, ids.tolist()
    (torch.Size([3, 2, 3]), [0, 1, 0])
"""

from __future__ import annotations

import copy
import math
import numbers
import os
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from rlpack.data import (
    GENERATORS,
    load_sequences,
    max_sequence_length,
    pad_sequences,
    resolve_size_range,
    validate_sequences,
)


def derive_seed(seed: int, stream: int) -> int:
    """A 63-bit seed of stream ``stream`` of a source seeded ``seed`` (numpy's SeedSequence),
    so streams of neighbouring numbers share no sequences.

    Examples:
        >>> derive_seed(0, 1) == derive_seed(0, 1) != derive_seed(0, 2)
        True
    """
    words = np.random.SeedSequence([int(seed), int(stream)]).generate_state(2, np.uint32)
    return (int(words[0]) << 31) ^ int(words[1])


class ItemSource:
    """Base class: a numbered stream of item sequences, padded to ``max_length``."""

    max_length: int
    name: str

    def __init__(self) -> None:
        self.position = 0  # id of the next unused sequence

    def get(self, ids: Tensor) -> Tensor:
        """Sequences by id: ``[len(ids), max_length, 3]`` int64."""
        raise NotImplementedError

    def take(self, count: int) -> tuple[Tensor, Tensor]:
        """The next ``count`` unused sequences and their ids."""
        ids = torch.arange(self.position, self.position + count)
        self.position += count
        return self.get(ids), self.wrap(ids)

    def wrap(self, ids: Tensor) -> Tensor:
        """Map stream positions to sequence ids (identity unless the set wraps)."""
        return ids

    def stream(self, seed: int) -> ItemSource:
        """Another stream of this source's sequences, one per ``seed`` (what a seeded gym
        reset plays): a generator's stream of a seed derived from ``(its seed, seed)``, or
        a fixed set in an order shuffled by ``seed``. The same ``seed`` gives the same stream."""
        raise NotImplementedError


class SequenceSource(ItemSource):
    """A fixed set of sequences (list, tensor or file); wraps around when used up.

    Args:
        sequences: a list of sequences, each a list (or ``[T, 3]`` tensor / array) of
            ``[w, l, h]`` items; a ``[S, T, 3]`` tensor or array (zero rows are
            padding); one sequence alone as a ``[T, 3]`` list, tensor or array (read
            as one sequence, never as T one-item sequences); or a path to a Zhao
            ``.pt`` / JSON sequence file. Sizes must be integers (``2.0`` is read as
            2; ``2.5``, NaN or inf are refused, naming the sequence and item).
        bin_size: used to refuse items that do not fit the bin and to strip
            Zhao's bin-sized end marker from ``.pt`` files.

    Raises:
        ValueError: no sequences, a sequence or item of the wrong shape, a
            non-integral, non-positive or too large size (naming sequence and item).
    """

    def __init__(self, sequences: Sequence | Tensor | str | os.PathLike, bin_size: tuple[int, int, int]):
        super().__init__()
        if isinstance(sequences, (str, os.PathLike)):
            self.name = os.path.basename(os.fspath(sequences))
            seqs = load_sequences(sequences, bin_size=bin_size)
            if not seqs:
                raise ValueError(f"{os.fspath(sequences)}: the file holds no sequences")
        else:
            self.name = "sequences"
            seqs = as_sequences(sequences)
        validate_sequences(seqs, bin_size)
        self.data = pad_sequences(seqs)
        self.max_length = self.data.shape[1]

    def __len__(self) -> int:
        return self.data.shape[0]

    def wrap(self, ids: Tensor) -> Tensor:
        return ids % len(self)

    def get(self, ids: Tensor) -> Tensor:
        return self.data[self.wrap(ids)]

    def stream(self, seed: int) -> ItemSource:
        order = torch.randperm(len(self), generator=torch.Generator().manual_seed(derive_seed(0, seed)))
        return _ShuffledSource(self, order)


class _ShuffledSource(SequenceSource):
    """A fixed set read in another order (position ``i`` -> sequence ``order[i % S]``)."""

    def __init__(self, base: SequenceSource, order: Tensor):  # noqa: D107 - shares base's data
        ItemSource.__init__(self)
        self.name, self.data, self.max_length, self.order = base.name, base.data, base.max_length, order

    def wrap(self, ids: Tensor) -> Tensor:
        return self.order[ids % len(self)]


class GeneratorSource(ItemSource):
    """Sequences made on the fly by a named generator (``"rs"``, ``"cut1"``, ``"cut2"``).

    Args:
        name: generator name, see :data:`rlpack.data.GENERATORS`.
        seed: the stream's seed; sequence ``i`` depends only on ``(seed, i)``.
        bin_size: bin ``(W, L, H)`` the sequences are cut from / sized for.
        size_range: ``(min, max)`` item side, inclusive, in cells or as fractions of the
            bin; ``None`` scales (2, 5) at 10 to the bin (:func:`rlpack.data.resolve_size_range`).
        length: items per RS sequence.
    """

    def __init__(self, name: str, seed: int, bin_size: tuple[int, int, int],
                 size_range: tuple[int, int] | tuple[float, float] | None = None, length: int = 100):
        super().__init__()
        if name not in GENERATORS:
            raise ValueError(f"unknown generator {name!r}; known: {sorted(GENERATORS)}")
        self.name = name
        self.seed = seed
        size_range = resolve_size_range(size_range, bin_size)  # in cells, read by the planner
        self.kwargs = dict(seed=seed, bin_size=tuple(bin_size), size_range=size_range)
        if name == "rs":
            self.kwargs["length"] = length
        self.max_length = max_sequence_length(name, tuple(bin_size), tuple(size_range), length)

    def stream(self, seed: int) -> ItemSource:
        out = copy.copy(self)
        out.position = 0
        out.seed = derive_seed(self.seed, seed)
        out.kwargs = {**self.kwargs, "seed": out.seed}
        return out

    def get(self, ids: Tensor) -> Tensor:
        make = GENERATORS[self.name]
        seqs = [make(int(i), **self.kwargs) for i in ids]
        return pad_sequences(seqs, length=self.max_length)


def _integral(value: Tensor, where: str) -> Tensor:
    """``value`` as int64 if every entry is a finite whole number, else a ``ValueError``."""
    if value.dtype == torch.bool:
        raise ValueError(f"{where}: sizes are booleans, expected integers")
    if value.dtype.is_floating_point:
        bad = ~torch.isfinite(value) | (value != value.round())
        if bool(bad.any()):
            item = int(bad.reshape(-1, 3).any(-1).nonzero()[0]) if value.dim() == 2 else 0
            shown = value.reshape(-1, 3)[item].tolist()
            label = f"{where} item {item}" if value.dim() == 2 else where
            raise ValueError(f"{label}: size {shown} is not a whole number of cells")
    elif value.dtype.is_complex:
        raise ValueError(f"{where}: sizes are complex numbers, expected integers")
    return value.long()


def _is_item(obj: object) -> bool:
    """True for one ``[w, l, h]`` item: three scalars (not a list of items)."""
    if isinstance(obj, (Tensor, np.ndarray)):
        return obj.ndim == 1
    return (isinstance(obj, (list, tuple)) and len(obj) == 3
            and all(isinstance(v, numbers.Number) or (isinstance(v, (Tensor, np.ndarray)) and v.ndim == 0)
                    for v in obj))


def _one_sequence(seq: object, where: str) -> Tensor:
    if isinstance(seq, (Tensor, np.ndarray)):
        value = torch.as_tensor(seq)
    else:
        if not isinstance(seq, (list, tuple)):
            raise ValueError(f"{where} is a {type(seq).__name__}, expected a list of [w, l, h] items")
        for i, item in enumerate(seq):
            if not _is_item(item):
                raise ValueError(f"{where} item {i} is {item!r}, expected [w, l, h]")
            for v in item:
                if isinstance(v, (bool, np.bool_)) or getattr(v, "dtype", None) == torch.bool:
                    raise ValueError(f"{where} item {i}: size {list(item)!r} holds booleans, "
                                     f"expected integers")
                f = float(v)
                if not math.isfinite(f) or f != round(f):
                    raise ValueError(f"{where} item {i}: size {list(item)!r} is not a whole number of cells")
        value = torch.tensor([[float(v) for v in item] for item in seq], dtype=torch.float64)
        if not len(seq):
            value = torch.zeros(0, 3, dtype=torch.long)
    if value.dim() != 2 or value.shape[-1] != 3:
        raise ValueError(f"{where} has shape {list(value.shape)}, expected [T, 3] items")
    return _integral(value, where)


def as_sequences(sequences: Sequence | Tensor | np.ndarray) -> list[Tensor]:
    """Read the ``sequences=`` argument of the env as a list of ``LongTensor[T, 3]``.

    A ``[S, T, 3]`` tensor or array loses its all-zero (padding) rows; a ``[T, 3]``
    one, or a list of ``[w, l, h]`` items, is one sequence; a list of sequences gives
    one each.

    Raises:
        ValueError: no sequence, a shape that is none of these, or a size that is not
            a whole number (naming the sequence and the item).

    Examples:
        >>> [s.shape[0] for s in as_sequences([[2, 2, 2], [3, 3, 3]])]  # one sequence
        [2]
        >>> [s.shape[0] for s in as_sequences([[[2, 2, 2]], [[3, 3, 3], [1, 1, 1]]])]
        [1, 2]
    """
    if isinstance(sequences, (Tensor, np.ndarray)):
        value = torch.as_tensor(sequences)
        if value.dim() == 2:
            value = value[None]
        if value.dim() != 3 or value.shape[-1] != 3:
            raise ValueError(f"sequences has shape {list(value.shape)}; expected [S, T, 3] "
                             f"(S sequences) or [T, 3] (one sequence)")
        seqs = [_integral(s, f"sequence {i}") for i, s in enumerate(value)]
        seqs = [s[(s != 0).any(-1)] for s in seqs]
    elif isinstance(sequences, (list, tuple)):
        if len(sequences) and _is_item(sequences):
            raise ValueError(f"sequences is one item {list(sequences)!r}; give a list of "
                             f"sequences, e.g. [[{list(sequences)!r}]]")
        if len(sequences) and all(_is_item(s) for s in sequences):
            sequences = [sequences]  # a [T, 3] list of items: one sequence
        seqs = [_one_sequence(s, f"sequence {i}") for i, s in enumerate(sequences)]
    else:
        raise ValueError(f"sequences must be a list, tensor, array or file path, got "
                         f"{type(sequences).__name__}")
    if not seqs:
        raise ValueError("sequences is empty: give at least one sequence of [w, l, h] items")
    return seqs
