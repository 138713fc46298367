"""Seeded generators of the RS, CUT-1 and CUT-2 item sequences (Zhao et al., 2021).

Every generator is a pure function of ``(seed, index)``: sequence ``index`` is drawn
from ``numpy.random.default_rng([seed, index])``, so sequences can be produced in any
order, in parallel, or one at a time, and always come out the same.

Items are ``[w, l, h]``: the size along x, y, z in grid cells. A sequence is a
``torch.LongTensor`` of shape ``[T, 3]``.

Item sides scale with the bin (:func:`resolve_size_range`): ``size_range=None`` (the
default) is :data:`DEFAULT_SIZE_FRACTION` ``(0.2, 0.5)`` of the bin's smallest side,
rounded half up: ``(2, 5)`` at 10 (the published sets, so 10x10x10 sequences are
unchanged), ``(4, 10)`` at 20, ``(6, 16)`` at 32, ``(20, 50)`` at 100. Floats are
fractions of that side, ints are cells.

* **RS**: sizes drawn i.i.d. and uniformly from the integer types
  ``{min..max}^3`` (64 types for ``size_range=(2, 5)``).
* **CUT-1**: the bin is cut into items (:func:`cut_bin`); items are sorted by the z of
  their front-left-bottom (FLB) corner, ties in random order.
* **CUT-2**: the same cut; items come in a random order that respects stacking
  dependency: an item comes only after every item it rests on.

Both CUT orders can be packed to 100% by dropping each item at its recorded position.

Example:
    >>> from rlpack.data.generators import make_sequences
    >>> seqs = make_sequences("cut1", 2, seed=0)
    >>> int((seqs[0].prod(dim=1)).sum())
    1000
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

__all__ = [
    "GENERATORS",
    "cut_bin",
    "generate_cut1",
    "generate_cut2",
    "generate_rs",
    "make_sequences",
    "max_sequence_length",
    "resolve_size_range",
]

DEFAULT_BIN_SIZE: tuple[int, int, int] = (10, 10, 10)
DEFAULT_SIZE_RANGE: tuple[int, int] = (2, 5)
#: the default item sides as fractions of the bin's smallest side: (2, 5) at 10
DEFAULT_SIZE_FRACTION: tuple[float, float] = (0.2, 0.5)
SizeRange = Sequence[int] | Sequence[float] | None


# --------------------------------------------------------------------------- checks
def _check_bin_size(bin_size: Sequence[int]) -> tuple[int, int, int]:
    dims = tuple(int(d) for d in bin_size)
    if len(dims) != 3 or any(d < 1 for d in dims):
        raise ValueError(f"bin_size must be 3 positive ints, got {tuple(bin_size)}")
    return dims  # type: ignore[return-value]


def resolve_size_range(size_range: SizeRange, bin_size: Sequence[int]) -> tuple[int, int]:
    """Item side range ``(min, max)`` in cells for a bin.

    Args:
        size_range: ``None`` (:data:`DEFAULT_SIZE_FRACTION` of the bin), two floats
            (fractions of the bin's smallest side) or two ints (cells).
        bin_size: ``(W, L, H)`` in cells.

    Returns:
        ``(min, max)`` in cells; a fraction is rounded half up and at least 1.

    Raises:
        ValueError: not two values, a fraction outside ``(0, 1]``, or ints and floats mixed.

    Examples:
        >>> resolve_size_range(None, (10, 10, 10)), resolve_size_range(None, (20, 20, 20))
        ((2, 5), (4, 10))
        >>> resolve_size_range((0.1, 0.25), (60, 40, 50)), resolve_size_range((3, 7), (60, 40, 50))
        ((4, 10), (3, 7))
    """
    if size_range is None:
        size_range = DEFAULT_SIZE_FRACTION
    if len(size_range) != 2:
        raise ValueError(f"size_range must be (min, max), got {tuple(size_range)}")
    floats = [isinstance(v, float) for v in size_range]
    if not any(floats):
        return int(size_range[0]), int(size_range[1])
    if not all(floats):
        raise ValueError(f"size_range mixes cells (int) and fractions (float): {tuple(size_range)}")
    if not all(0.0 < v <= 1.0 for v in size_range):
        raise ValueError(f"size_range fractions must lie in (0, 1], got {tuple(size_range)}")
    side = min(int(d) for d in bin_size)
    lo, hi = (max(1, int(np.floor(v * side + 0.5))) for v in size_range)
    return lo, hi


def _check_size_range(size_range: SizeRange, bin_size: tuple[int, int, int]) -> tuple[int, int]:
    size_range = resolve_size_range(size_range, bin_size)
    if len(size_range) != 2:
        raise ValueError(f"size_range must be (min, max), got {tuple(size_range)}")
    lo, hi = int(size_range[0]), int(size_range[1])
    if lo < 1:
        raise ValueError(f"size_range min must be >= 1, got {lo}")
    if lo > hi:
        raise ValueError(f"size_range min ({lo}) must be <= max ({hi})")
    if hi > min(bin_size):
        raise ValueError(f"size_range max ({hi}) exceeds the smallest bin dimension {bin_size}")
    return lo, hi


def _check_index(index: int, seed: int) -> None:
    if index < 0 or seed < 0:
        raise ValueError(f"index and seed must be >= 0, got index={index}, seed={seed}")


def _rng(seed: int, index: int) -> np.random.Generator:
    _check_index(index, seed)
    return np.random.default_rng([int(seed), int(index)])


# ---------------------------------------------------------------------------- cutting
def _splittable(n: int, lo: int, hi: int) -> bool:
    """Whether length ``n`` is a sum of integers in ``[lo, hi]`` (``k*lo <= n <= k*hi``).

    The smallest candidate ``k`` is ``ceil(n / hi)``; if it fails, larger ``k`` fail too.
    """
    return n >= lo and -(-n // hi) * lo <= n


def _cut_positions(n: int, lo: int, hi: int) -> list[int]:
    """Cut offsets ``c`` that split length ``n`` into two splittable parts ``c, n - c``."""
    return [c for c in range(lo, n - lo + 1) if _splittable(c, lo, hi) and _splittable(n - c, lo, hi)]


def cut_bin(
    rng: np.random.Generator,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cut the bin into items whose sizes all lie in ``size_range`` (cutting stock).

    Starting from the whole bin, any part longer than ``max`` along some axis is split
    in two, until every part fits ``size_range`` in every dimension. The cut axis is
    drawn uniformly among the part's axes longer than ``max``, and the cut offset
    uniformly among that axis's valid offsets. (Cutting only too-long axes reproduces
    the published CUT files: about 26 items per 10x10x10 bin, larger sides favoured.)

    A cut is valid only if **both** parts stay *splittable* along that axis, i.e. their
    length is a sum of integers in ``[min, max]`` (for example, with ``size_range=(3, 4)``
    a length 10 may be cut 3+7, 4+6, 6+4 or 7+3 but not 5+5, since 5 can never be cut
    into pieces of 3..4). A splittable length above ``max`` always has a valid cut (split
    off one piece of its decomposition), and the bin dimensions are checked to be
    splittable, so the process always terminates with all items inside ``size_range``.
    A bin dimension that is not splittable raises ``ValueError``.

    Args:
        rng: Source of randomness.
        bin_size: ``(W, L, H)`` of the bin in cells.
        size_range: ``(min, max)`` item side (see :func:`resolve_size_range`; ``None``:
            scaled to the bin).

    Returns:
        ``(sizes, positions)``, both ``LongTensor[T, 3]``: item sizes ``[w, l, h]`` and
        their FLB corners ``[x, y, z]``, in generation order (not a packing order).

    Raises:
        ValueError: On a bad ``bin_size``/``size_range`` or a bin that cannot be cut.

    Example:
        >>> import numpy as np
        >>> sizes, pos = cut_bin(np.random.default_rng(0))
        >>> int(sizes.prod(dim=1).sum())
        1000
    """
    dims = _check_bin_size(bin_size)
    lo, hi = _check_size_range(size_range, dims)
    for axis, n in enumerate(dims):
        if not _splittable(n, lo, hi):
            raise ValueError(
                f"bin dimension {n} (axis {'xyz'[axis]}) cannot be cut into pieces of size {lo}..{hi}"
            )

    cuts: dict[int, list[int]] = {}  # length -> valid cut offsets (memoised)
    sizes: list[tuple[int, ...]] = []
    positions: list[tuple[int, ...]] = []
    stack: list[tuple[tuple[int, ...], tuple[int, ...]]] = [(dims, (0, 0, 0))]
    while stack:
        size, pos = stack.pop()
        if max(size) <= hi:
            sizes.append(size)
            positions.append(pos)
            continue
        axes = [a for a in range(3) if size[a] > hi]
        axis = axes[int(rng.integers(len(axes)))]
        if size[axis] not in cuts:
            cuts[size[axis]] = _cut_positions(size[axis], lo, hi)
        options = cuts[size[axis]]
        c = options[int(rng.integers(len(options)))]
        first = list(size)
        first[axis] = c
        second = list(size)
        second[axis] = size[axis] - c
        pos2 = list(pos)
        pos2[axis] += c
        stack.append((tuple(first), pos))
        stack.append((tuple(second), tuple(pos2)))
    return torch.tensor(sizes, dtype=torch.long), torch.tensor(positions, dtype=torch.long)


# ---------------------------------------------------------------------------- orders
def _z_order(rng: np.random.Generator, sizes: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Permutation sorting by FLB z ascending, ties in random order."""
    shuffled = rng.permutation(len(positions))
    return shuffled[np.argsort(positions[shuffled, 2], kind="stable")]


def _supports(sizes: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``below[j, i]`` is True when item ``j`` rests on item ``i``.

    That is, ``i``'s top face touches ``j``'s bottom face with a footprint overlap > 0.
    """
    lo, hi = positions, positions + sizes
    touch = hi[None, :, 2] == lo[:, None, 2]
    overlap_x = np.minimum(hi[:, None, 0], hi[None, :, 0]) > np.maximum(lo[:, None, 0], lo[None, :, 0])
    overlap_y = np.minimum(hi[:, None, 1], hi[None, :, 1]) > np.maximum(lo[:, None, 1], lo[None, :, 1])
    return touch & overlap_x & overlap_y


def _dependency_order(rng: np.random.Generator, sizes: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Random topological order: each step picks uniformly among items whose supports are placed."""
    below = _supports(sizes, positions)
    waiting = below.sum(axis=1)  # number of unplaced supports of each item
    available = [int(i) for i in np.flatnonzero(waiting == 0)]
    order = []
    while available:
        item = available.pop(int(rng.integers(len(available))))
        order.append(item)
        for upper in np.flatnonzero(below[:, item]):
            waiting[upper] -= 1
            if waiting[upper] == 0:
                available.append(int(upper))
    return np.asarray(order, dtype=np.int64)


def _ordered_cut(
    index: int,
    seed: int,
    bin_size: Sequence[int],
    size_range: SizeRange,
    order_fn: Callable[[np.random.Generator, np.ndarray, np.ndarray], np.ndarray],
    return_positions: bool,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    rng = _rng(seed, index)
    sizes, positions = cut_bin(rng, bin_size, size_range)
    perm = torch.from_numpy(order_fn(rng, sizes.numpy(), positions.numpy()))
    sizes, positions = sizes[perm], positions[perm]
    return (sizes, positions) if return_positions else sizes


# ------------------------------------------------------------------------ generators
def generate_rs(
    index: int,
    *,
    seed: int = 0,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
    length: int = 100,
) -> torch.Tensor:
    """RS sequence ``index``: ``length`` sizes i.i.d. uniform over ``{min..max}^3``.

    Args:
        index: Sequence number (>= 0).
        seed: Generator seed (>= 0).
        bin_size: ``(W, L, H)``; only used to check ``size_range``.
        size_range: ``(min, max)`` item side (see :func:`resolve_size_range`).
        length: Number of items.

    Returns:
        ``LongTensor[length, 3]``.

    Example:
        >>> generate_rs(0, length=5).shape
        torch.Size([5, 3])
    """
    lo, hi = _check_size_range(size_range, _check_bin_size(bin_size))
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    sizes = _rng(seed, index).integers(lo, hi + 1, size=(length, 3))
    return torch.from_numpy(sizes.astype(np.int64))


def generate_cut1(
    index: int,
    *,
    seed: int = 0,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
    return_positions: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """CUT-1 sequence ``index``: a cut of the bin, sorted by FLB z (ties random).

    Args:
        index: Sequence number (>= 0).
        seed: Generator seed (>= 0).
        bin_size: ``(W, L, H)`` of the bin.
        size_range: ``(min, max)`` item side (see :func:`resolve_size_range`).
        return_positions: Also return the items' FLB corners (a 100% packing).

    Returns:
        ``LongTensor[T, 3]`` sizes, or ``(sizes, positions)`` if ``return_positions``.

    Example:
        >>> sizes, pos = generate_cut1(0, return_positions=True)
        >>> bool((pos[1:, 2] >= pos[:-1, 2]).all())
        True
    """
    return _ordered_cut(index, seed, bin_size, size_range, _z_order, return_positions)


def generate_cut2(
    index: int,
    *,
    seed: int = 0,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
    return_positions: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """CUT-2 sequence ``index``: a cut of the bin in a random stacking-dependency order.

    An item comes only after every item it rests on (top face touching its bottom face
    with footprint overlap > 0); at each step the next item is drawn uniformly among
    the items whose supports have all come.

    Args:
        index: Sequence number (>= 0).
        seed: Generator seed (>= 0).
        bin_size: ``(W, L, H)`` of the bin.
        size_range: ``(min, max)`` item side (see :func:`resolve_size_range`).
        return_positions: Also return the items' FLB corners (a 100% packing).

    Returns:
        ``LongTensor[T, 3]`` sizes, or ``(sizes, positions)`` if ``return_positions``.

    Example:
        >>> int(generate_cut2(3).prod(dim=1).sum())
        1000
    """
    return _ordered_cut(index, seed, bin_size, size_range, _dependency_order, return_positions)


GENERATORS: dict[str, Callable[..., torch.Tensor]] = {
    "rs": generate_rs,
    "cut1": generate_cut1,
    "cut2": generate_cut2,
}


def _check_name(name: str) -> None:
    if name not in GENERATORS:
        raise ValueError(f"unknown sequence generator {name!r}; valid names: {sorted(GENERATORS)}")


def make_sequences(
    name: str,
    num: int,
    *,
    first: int = 0,
    seed: int = 0,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
    length: int = 100,
) -> list[torch.Tensor]:
    """Sequences ``first .. first + num - 1`` of generator ``name``.

    Args:
        name: ``"rs"``, ``"cut1"`` or ``"cut2"``.
        num: How many sequences.
        first: Index of the first sequence.
        seed: Generator seed.
        bin_size: ``(W, L, H)`` of the bin.
        size_range: ``(min, max)`` item side (see :func:`resolve_size_range`).
        length: Items per sequence (``"rs"`` only; CUT lengths follow from the cut).

    Returns:
        A list of ``num`` ``LongTensor[T, 3]``.

    Example:
        >>> [s.shape[0] for s in make_sequences("rs", 2, length=7)]
        [7, 7]
    """
    _check_name(name)
    if num < 0:
        raise ValueError(f"num must be >= 0, got {num}")
    kwargs: dict = {"seed": seed, "bin_size": bin_size, "size_range": size_range}
    if name == "rs":
        kwargs["length"] = length
    generate = GENERATORS[name]
    return [generate(i, **kwargs) for i in range(first, first + num)]


def max_sequence_length(
    name: str,
    bin_size: Sequence[int] = DEFAULT_BIN_SIZE,
    size_range: SizeRange = None,
    length: int = 100,
) -> int:
    """Upper bound on the length of any sequence of generator ``name`` (for padding).

    ``"rs"``: ``length``; CUT sets: ``W * L * H // min**3`` (no item is smaller).

    Example:
        >>> max_sequence_length("cut1", (10, 10, 10), (2, 5))
        125
    """
    _check_name(name)
    dims = _check_bin_size(bin_size)
    lo, _ = _check_size_range(size_range, dims)
    if name == "rs":
        return int(length)
    return dims[0] * dims[1] * dims[2] // lo**3
