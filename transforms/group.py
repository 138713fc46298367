"""The symmetry group of the bin: the dihedral group D4 of the square, as integers ``0..7``.

``g = 0..3`` rotate the ``(x, y)`` plane by ``g`` quarter turns counter-clockwise;
``g = 4..7`` apply the rotation ``g - 4`` and then mirror x. This module knows only
the group (products, inverses, matrices) and how it permutes the env's orientation
channels; :mod:`rlpack.transforms.symmetry` applies it to packing data.

Example:
    >>> compose(1, inverse(1))
    0
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np

__all__ = [
    "ELEMENT_NAMES",
    "INVERSE_TABLE",
    "MIRROR_X",
    "MULTIPLICATION_TABLE",
    "NUM_ELEMENTS",
    "QUARTER_TURN",
    "allowed_elements",
    "check_element",
    "compose",
    "inverse",
    "linear_part",
    "orientation_permutation",
    "orientation_table",
    "swaps_axes",
    "transformed_bin_size",
]

NUM_ELEMENTS = 8
"""Order of the dihedral group of the square."""

ELEMENT_NAMES = (
    "identity",
    "rot90",
    "rot180",
    "rot270",
    "mirror_x",
    "rot90_mirror_x",
    "rot180_mirror_x",
    "rot270_mirror_x",
)
"""Human-readable names of ``g = 0..7``."""

# Mirror of the env's orientation table (``rlpack.envs.core.ORIENTATIONS``),
# used only while that module is not importable.
_FALLBACK_ORIENTATIONS = {
    0: [(0, 1, 2)],
    1: [(0, 1, 2), (1, 0, 2)],
    5: [(0, 1, 2), (1, 0, 2), (0, 2, 1), (2, 0, 1), (1, 2, 0), (2, 1, 0)],
}

QUARTER_TURN = np.array([[0, -1], [1, 0]], dtype=np.int64)
"""One counter-clockwise quarter turn of ``(x, y)``: ``(x, y) -> (-y, x)``."""
MIRROR_X = np.array([[-1, 0], [0, 1]], dtype=np.int64)
"""The mirror of x: ``(x, y) -> (-x, y)``."""


def check_element(g: int) -> None:
    """Raise ``ValueError`` unless ``g`` is a group element (``0..7``)."""
    if not 0 <= int(g) < NUM_ELEMENTS:
        raise ValueError(f"group element must be in 0..7, got {g}")


def linear_part(g: int) -> np.ndarray:
    """The 2x2 signed permutation matrix of element ``g`` acting on ``(x, y)``.

    Args:
        g: group element in ``0..7``.

    Returns:
        ``int64`` array ``A`` with ``(x'', y'') = A @ (x, y) + t`` for some
        translation ``t`` that keeps the bin in place.

    Example:
        >>> linear_part(1).tolist()
        [[0, -1], [1, 0]]
    """
    check_element(g)
    a = np.linalg.matrix_power(QUARTER_TURN, g % 4)
    return MIRROR_X @ a if g >= 4 else a


def _element_of(a: np.ndarray) -> int:
    for g in range(NUM_ELEMENTS):
        if np.array_equal(linear_part(g), a):
            return g
    raise AssertionError(f"not a group element: {a}")


def _buildtables() -> tuple[tuple[tuple[int, ...], ...], tuple[int, ...]]:
    mul = tuple(
        tuple(_element_of(linear_part(g) @ linear_part(h)) for h in range(NUM_ELEMENTS))
        for g in range(NUM_ELEMENTS)
    )
    inv = tuple(_element_of(linear_part(g).T) for g in range(NUM_ELEMENTS))
    return mul, inv


MULTIPLICATION_TABLE, INVERSE_TABLE = _buildtables()
"""``MULTIPLICATION_TABLE[g][h]`` is ``compose(g, h)`` (``h`` first, then ``g``);
``INVERSE_TABLE[g]`` is ``inverse(g)``."""


def compose(g: int, h: int) -> int:
    """The element ``g . h``: apply ``h`` first, then ``g``.

    ``apply_symmetry(apply_symmetry(td, h, ...), g, ...)`` equals
    ``apply_symmetry(td, compose(g, h), ...)``.

    Example:
        >>> compose(1, 1)  # two quarter turns are a half turn
        2
        >>> compose(4, 4)  # mirroring twice is the identity
        0
    """
    check_element(g)
    check_element(h)
    return MULTIPLICATION_TABLE[g][h]


def inverse(g: int) -> int:
    """The element undoing ``g``.

    Example:
        >>> inverse(1), inverse(3), inverse(5)
        (3, 1, 5)
    """
    check_element(g)
    return INVERSE_TABLE[g]


def swaps_axes(g: int) -> bool:
    """Whether ``g`` turns the bin by an odd number of quarter turns.

    Such elements map a ``[W, L]`` height map to ``[L, W]`` and swap every
    item's ``w`` and ``l``.

    Example:
        >>> [swaps_axes(g) for g in range(8)]
        [False, True, False, True, False, True, False, True]
    """
    check_element(g)
    return g % 2 == 1


def allowed_elements(
    bin_size: Sequence[int], allow_shape_change: bool = False
) -> tuple[int, ...]:
    """The elements usable as augmentations for a bin.

    Args:
        bin_size: ``(W, L)`` or ``(W, L, H)``.
        allow_shape_change: for a rectangular bin (``W != L``), also return the
            odd quarter turns that turn the bin into ``L x W`` (for networks
            that accept both shapes). Square bins always get all 8.

    Example:
        >>> allowed_elements((10, 10, 10))
        (0, 1, 2, 3, 4, 5, 6, 7)
        >>> allowed_elements((10, 8, 10))
        (0, 2, 4, 6)
    """
    w, l = int(bin_size[0]), int(bin_size[1])
    if w == l or allow_shape_change:
        return tuple(range(NUM_ELEMENTS))
    return (0, 2, 4, 6)


def transformed_bin_size(bin_size: Sequence[int], g: int) -> tuple[int, ...]:
    """The bin size of the image problem: ``(L, W, H)`` for odd quarter turns.

    Example:
        >>> transformed_bin_size((10, 8, 6), 1)
        (8, 10, 6)
    """
    size = tuple(int(s) for s in bin_size)
    if swaps_axes(g):
        return (size[1], size[0]) + size[2:]
    return size


def orientation_table(rotations: int) -> list[tuple[int, int, int]]:
    """The env's orientation table ``ORIENTATIONS[rotations]``.

    Read from ``rlpack.envs.core`` when that module exists, else from a mirror
    of the documented table (k=0: identity; k=1: + w/l swap; k=5: all 6
    permutations).

    Example:
        >>> orientation_table(1)
        [(0, 1, 2), (1, 0, 2)]
    """
    return [tuple(int(i) for i in p) for p in _orientations(int(rotations))]


@functools.lru_cache(maxsize=None)
def _orientations(rotations: int) -> tuple[tuple[int, int, int], ...]:
    try:
        from rlpack.envs.core import ORIENTATIONS as table  # noqa: N811
    except ImportError:
        table = _FALLBACK_ORIENTATIONS
    try:
        perms = table[rotations]
    except (KeyError, IndexError):
        raise ValueError(f"no orientation table for rotations={rotations}") from None
    return tuple(tuple(int(i) for i in p) for p in perms)


def orientation_permutation(g: int, rotations: int) -> list[int]:
    """Where each orientation channel goes under ``g``.

    Channel ``o`` of an item ``d`` places a box of size ``d[p_o]``. Under
    ``g`` the item becomes ``g(d)`` (``w, l`` swapped for odd quarter turns)
    and the placed box becomes ``g(d[p_o])``; the returned ``sigma`` satisfies
    ``g(d)[p_sigma[o]] == g(d[p_o])`` for every ``d``. Since the buffer item
    itself turns, ``sigma`` is the identity for ``k=0`` and ``k=1``; for
    ``k=5`` odd quarter turns swap channels 2<->5 and 3<->4.

    Example:
        >>> orientation_permutation(1, 1)
        [0, 1]
        >>> orientation_permutation(1, 5)
        [0, 1, 5, 4, 3, 2]
    """
    check_element(g)
    perms = [tuple(p) for p in _orientations(int(rotations))]
    if not swaps_axes(g):
        return list(range(len(perms)))
    q = (1, 0, 2)
    sigma = []
    for p in perms:
        # g(d)[p'] = d[q[p']] must equal g(d[p]) = d[p[q]]  =>  p' = q o p o q.
        conj = tuple(q[p[q[i]]] for i in range(3))
        if conj not in perms:
            raise ValueError(
                f"orientation table for rotations={rotations} is not closed "
                f"under the w/l swap: {conj} missing"
            )
        sigma.append(perms.index(conj))
    return sigma
