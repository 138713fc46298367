"""Symmetry augmentation for packing data: the bin's dihedral group and replay-buffer transforms.

Example:
    >>> from rlpack.transforms import apply_symmetry, compose, inverse
    >>> compose(1, inverse(1))
    0
"""

from .group import (
    ELEMENT_NAMES,
    INVERSE_TABLE,
    MULTIPLICATION_TABLE,
    NUM_ELEMENTS,
    allowed_elements,
    compose,
    inverse,
    linear_part,
    orientation_permutation,
    orientation_table,
    swaps_axes,
    transformed_bin_size,
)
from .replay import RandomSymmetry, SymmetryExpand
from .symmetry import SymmetryKeys, apply_symmetry

__all__ = [
    "ELEMENT_NAMES",
    "INVERSE_TABLE",
    "MULTIPLICATION_TABLE",
    "NUM_ELEMENTS",
    "RandomSymmetry",
    "SymmetryExpand",
    "SymmetryKeys",
    "allowed_elements",
    "apply_symmetry",
    "compose",
    "inverse",
    "linear_part",
    "orientation_permutation",
    "orientation_table",
    "swaps_axes",
    "transformed_bin_size",
]
