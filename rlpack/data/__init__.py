"""Item sequences for online 3D bin packing: generators, files and checks.

An item is ``[w, l, h]``, its size along x, y, z in grid cells. A sequence is a
``torch.LongTensor`` of shape ``[T, 3]``; a batch of sequences is zero-padded to
``[S, T_max, 3]`` (:func:`pad_sequences`), so an all-zero row means "no item".

* :mod:`rlpack.data.generators`: seeded RS / CUT-1 / CUT-2 generators; sequence
  ``index`` is a pure function of ``(seed, index)``.
* :mod:`rlpack.data.io`: load the Zhao et al. (2021) ``.pt`` test sets and JSON files,
  save JSON, pad and validate.
* :mod:`rlpack.data.boxes`: your own boxes in cm: read a CSV / JSON, put them on the
  grid, write a plan back in cm.

JSON sequence-file format:
    A UTF-8 JSON list of sequences; each sequence is a list of items and each item a
    list of 3 positive ints ``[w, l, h]``. ``save_sequences`` writes one sequence per
    line::

        [
        [[2,3,4],[5,5,2]],
        [[3,3,3]]
        ]

    No sentinel is written. On reading, trailing all-zero items (padding) are dropped;
    a trailing item equal to the bin size (Zhao's end marker, ``[10, 10, 10]`` by
    default) is stripped only from Zhao's own files (``.pt``, or JSON copies named
    ``cut_1`` / ``cut_2`` / ``rs``: :func:`is_zhao_file`); elsewhere it is an item.

Example:
    >>> from rlpack.data import make_sequences, pad_sequences, validate_sequences
    >>> seqs = make_sequences("cut2", 4, seed=1)
    >>> validate_sequences(seqs, (10, 10, 10))
    >>> pad_sequences(seqs, length=125).shape
    torch.Size([4, 125, 3])
"""

from rlpack.data.boxes import Grid, plan_in_cm, read_boxes, to_grid
from rlpack.data.generators import (
    GENERATORS,
    cut_bin,
    generate_cut1,
    generate_cut2,
    generate_rs,
    make_sequences,
    max_sequence_length,
    resolve_size_range,
)
from rlpack.data.io import (
    ZHAO_FILES,
    find_zhao,
    is_zhao_file,
    load_sequences,
    pad_sequences,
    save_sequences,
    validate_sequences,
    zhao_path,
)

__all__ = [
    "GENERATORS",
    "Grid",
    "ZHAO_FILES",
    "cut_bin",
    "find_zhao",
    "generate_cut1",
    "generate_cut2",
    "generate_rs",
    "is_zhao_file",
    "load_sequences",
    "make_sequences",
    "max_sequence_length",
    "pad_sequences",
    "plan_in_cm",
    "read_boxes",
    "resolve_size_range",
    "save_sequences",
    "to_grid",
    "validate_sequences",
    "zhao_path",
]
