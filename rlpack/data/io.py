"""Reading, writing, padding and checking item-sequence files.

Two formats are read: the Zhao et al. (2021) ``.pt`` test sets (legacy torch pickles of
nested int lists) and rlpack's JSON sequence files (see :mod:`rlpack.data`). Only JSON
is written.

Example:
    >>> seqs = load_sequences(zhao_path("cut1"))  # doctest: +SKIP
    >>> batch = pad_sequences(seqs)  # doctest: +SKIP
    >>> batch.shape  # doctest: +SKIP
    torch.Size([2100, 45, 3])
"""

from __future__ import annotations

import json
import os
import pathlib
import pickle
from collections.abc import Sequence

import torch

from rlpack.atomic import write_text

__all__ = [
    "ZHAO_FILES",
    "find_zhao",
    "is_zhao_file",
    "load_sequences",
    "pad_sequences",
    "save_sequences",
    "validate_sequences",
    "zhao_path",
]

ZHAO_FILES: dict[str, str] = {"cut1": "cut_1.pt", "cut2": "cut_2.pt", "rs": "rs.pt"}
_DEFAULT_SENTINEL = (10, 10, 10)
_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C  # torch's legacy serialization magic number
_LEGACY_PROTOCOL = 1001

PathLike = str | os.PathLike


# ------------------------------------------------------------------------------ paths
def zhao_path(name: str, root: PathLike | None = None) -> pathlib.Path:
    """Path of a Zhao et al. (2021) test set.

    The folder is ``root``, else the ``RLPACK_ZHAO_DIR`` environment variable, else
    ``<repo root>/../shared/datasets/zhao2021``. The files are never copied into the repo.

    Args:
        name: ``"cut1"``, ``"cut2"`` or ``"rs"``.
        root: Folder holding ``cut_1.pt``, ``cut_2.pt`` and ``rs.pt``.

    Returns:
        The file's path (it is not checked to exist).

    Example:
        >>> zhao_path("cut2", "/data").as_posix()
        '/data/cut_2.pt'
    """
    if name not in ZHAO_FILES:
        raise ValueError(f"unknown Zhao data set {name!r}; valid names: {sorted(ZHAO_FILES)}")
    if root is None:
        root = os.environ.get("RLPACK_ZHAO_DIR") or None  # set but empty: unset
    if root is None:
        repo_root = pathlib.Path(__file__).resolve().parents[2]
        root = repo_root.parent / "shared" / "datasets" / "zhao2021"
    return pathlib.Path(root) / ZHAO_FILES[name]


def find_zhao(name: str, root: PathLike | None = None) -> pathlib.Path:
    """:func:`zhao_path`, checked to exist.

    Raises:
        FileNotFoundError: naming the path looked at and ``RLPACK_ZHAO_DIR``, the
            environment variable that points at the folder from any checkout.

    Example:
        >>> find_zhao("cut1", "/nonexistent")
        Traceback (most recent call last):
        ...
        FileNotFoundError: Zhao test set 'cut1' not found at /nonexistent/cut_1.pt; set RLPACK_ZHAO_DIR to the folder holding cut_1.pt, cut_2.pt and rs.pt
    """
    path = zhao_path(name, root)
    if not path.is_file():
        files = ", ".join(list(ZHAO_FILES.values())[:-1]) + f" and {list(ZHAO_FILES.values())[-1]}"
        raise FileNotFoundError(f"Zhao test set {name!r} not found at {path}; set RLPACK_ZHAO_DIR "
                                f"to the folder holding {files}")
    return path


# ---------------------------------------------------------------------------- reading
class _ListsOnlyUnpickler(pickle.Unpickler):
    """Unpickler that refuses every global: only builtin containers and scalars load."""

    def find_class(self, module: str, name: str):  # noqa: D102
        raise pickle.UnpicklingError(f"refusing to load global {module}.{name}")


def _load_legacy_pt(path: pathlib.Path) -> object:
    """Read a legacy (non-zip) torch file holding no tensors, without running any code."""
    with open(path, "rb") as f:

        def next_record() -> object:
            return _ListsOnlyUnpickler(f).load()

        if next_record() != _LEGACY_MAGIC:
            raise pickle.UnpicklingError("not a legacy torch file (bad magic number)")
        if next_record() != _LEGACY_PROTOCOL:
            raise pickle.UnpicklingError("unsupported legacy torch protocol version")
        next_record()  # sys_info
        obj = next_record()
        if next_record() != []:
            raise pickle.UnpicklingError("file holds tensor storages; expected plain int lists")
    return obj


def _load_pt(path: pathlib.Path) -> object:
    try:
        obj = torch.load(path, weights_only=True)
    except Exception as torch_error:  # noqa: BLE001 - any failure: try the strict reader
        try:
            return _load_legacy_pt(path)
        except Exception as legacy_error:  # noqa: BLE001
            torch_reason = (str(torch_error).splitlines() or [""])[0]
            raise ValueError(
                f"{path}: not a readable sequence file (torch.load: {type(torch_error).__name__}: "
                f"{torch_reason}; legacy reader: {type(legacy_error).__name__}: {legacy_error})"
            ) from None
    return obj.tolist() if isinstance(obj, torch.Tensor) else obj


def _load_json(path: pathlib.Path) -> object:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from None


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _to_sequences(obj: object, path: pathlib.Path, sentinel: tuple[int, ...] | None) -> list[torch.Tensor]:
    if not isinstance(obj, list):
        raise ValueError(f"{path}: expected a list of sequences, got {type(obj).__name__}")
    sequences = []
    for s, seq in enumerate(obj):
        if not isinstance(seq, list):
            raise ValueError(f"{path}: sequence {s} is a {type(seq).__name__}, expected a list of items")
        for i, item in enumerate(seq):
            if not (isinstance(item, list) and len(item) == 3 and all(_is_int(v) for v in item)):
                raise ValueError(f"{path}: sequence {s} item {i} is {item!r}, expected [w, l, h] ints")
        end = len(seq)
        while end and ((sentinel is not None and tuple(seq[end - 1]) == sentinel) or not any(seq[end - 1])):
            end -= 1
        sequences.append(torch.tensor(seq[:end], dtype=torch.long).reshape(-1, 3))
    return sequences


def is_zhao_file(path: PathLike) -> bool:
    """Whether ``path`` is in Zhao et al.'s format, whose sequences may end with a bin-sized
    end marker: a ``.pt`` / ``.pth`` file, or a JSON copy named like one of their test sets
    (``cut_1.json``, ``cut_2.json``, ``rs.json``).

    Example:
        >>> is_zhao_file("data/cut_2.json"), is_zhao_file("mine.json"), is_zhao_file("x.pt")
        (True, False, True)
    """
    path = pathlib.Path(path)
    stems = {pathlib.Path(name).stem for name in ZHAO_FILES.values()}
    return path.suffix.lower() in (".pt", ".pth") or (path.suffix.lower() == ".json" and path.stem in stems)


def load_sequences(path: PathLike, *, bin_size: Sequence[int] | None = None,
                   end_marker: bool | None = None) -> list[torch.Tensor]:
    """Load item sequences from a Zhao ``.pt`` file or a JSON sequence file.

    Trailing all-zero items are padding and are dropped. Zhao et al.'s files end some
    sequences with an end marker, an item equal to the bin (``bin_size`` if given, else
    ``[10, 10, 10]``); it is stripped only from their files (:func:`is_zhao_file`:
    ``.pt`` files and JSON copies named ``cut_1`` / ``cut_2`` / ``rs``). In any other
    file a bin-sized last item is an item. If ``bin_size`` is given, the sequences are
    also checked with :func:`validate_sequences`.

    Args:
        path: A ``.pt``/``.pth`` file (nested int lists) or a ``.json`` file.
        bin_size: ``(W, L, H)`` of the bin the sequences are meant for.
        end_marker: strip trailing bin-sized items (True), never (False), or only for
            Zhao's files (None, the default).

    Returns:
        A list of ``LongTensor[T, 3]``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: Unknown suffix, corrupt file, wrong structure, or (with
            ``bin_size``) an item that does not fit the bin.

    Example:
        >>> seqs = load_sequences(zhao_path("rs"))  # doctest: +SKIP
        >>> seqs[0].shape  # doctest: +SKIP
        torch.Size([100, 3])
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sequence file not found: {path}")
    suffix = path.suffix.lower()
    if suffix in (".pt", ".pth"):
        obj = _load_pt(path)
    elif suffix == ".json":
        obj = _load_json(path)
    else:
        raise ValueError(f"{path}: unknown sequence file format {suffix!r} (expected .pt, .pth or .json)")
    sentinel = tuple(int(d) for d in bin_size) if bin_size is not None else _DEFAULT_SENTINEL
    if not (is_zhao_file(path) if end_marker is None else end_marker):
        sentinel = None
    sequences = _to_sequences(obj, path, sentinel)
    if bin_size is not None:
        try:
            validate_sequences(sequences, bin_size)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
    return sequences


# ---------------------------------------------------------------------------- writing
def save_sequences(path: PathLike, sequences: Sequence[torch.Tensor | Sequence[Sequence[int]]]) -> None:
    """Write sequences to a JSON sequence file, atomically (temp file + ``os.replace``).

    One sequence per line, so files diff well.

    Args:
        path: Destination ``.json`` file; its folder must exist.
        sequences: ``LongTensor[T, 3]`` or nested ``[w, l, h]`` lists.

    Example:
        >>> save_sequences("/tmp/seqs.json", [torch.tensor([[2, 3, 4]])])
        >>> load_sequences("/tmp/seqs.json")[0].tolist()
        [[2, 3, 4]]
    """
    path = pathlib.Path(path)
    lines = []
    for s, seq in enumerate(sequences):
        items = torch.as_tensor(seq, dtype=torch.long)
        if items.ndim != 2 or items.shape[1] != 3:
            raise ValueError(f"sequence {s} has shape {list(items.shape)}, expected [T, 3]")
        lines.append(json.dumps(items.tolist(), separators=(",", ":")))
    text = "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"
    write_text(path, text)


# ---------------------------------------------------------------------------- helpers
def pad_sequences(sequences: Sequence[torch.Tensor], length: int | None = None) -> torch.Tensor:
    """Stack sequences into one zero-padded ``LongTensor[S, length, 3]``.

    Args:
        sequences: ``LongTensor[T_i, 3]`` each.
        length: Padded length; defaults to the longest sequence.

    Raises:
        ValueError: A sequence is longer than ``length`` or is not ``[T, 3]``.

    Example:
        >>> pad_sequences([torch.ones(2, 3, dtype=torch.long)], length=4)[0, :, 0].tolist()
        [1, 1, 0, 0]
    """
    if length is None:
        length = max((len(s) for s in sequences), default=0)
    out = torch.zeros(len(sequences), length, 3, dtype=torch.long)
    for s, seq in enumerate(sequences):
        if seq.ndim != 2 or seq.shape[1] != 3:
            raise ValueError(f"sequence {s} has shape {list(seq.shape)}, expected [T, 3]")
        if len(seq) > length:
            raise ValueError(f"sequence {s} has {len(seq)} items, more than length={length}")
        out[s, : len(seq)] = seq
    return out


def validate_sequences(sequences: Sequence[torch.Tensor], bin_size: Sequence[int]) -> None:
    """Check that every sequence is a non-empty ``[T, 3]`` int tensor of items that fit the bin.

    Args:
        sequences: ``LongTensor[T, 3]`` each.
        bin_size: ``(W, L, H)``; item side ``d`` must satisfy ``1 <= size[d] <= bin_size[d]``.

    Raises:
        ValueError: Naming the sequence index (and item index) of the first problem.

    Example:
        >>> validate_sequences([torch.tensor([[11, 2, 2]])], (10, 10, 10))
        Traceback (most recent call last):
        ...
        ValueError: sequence 0 item 0: size [11, 2, 2] exceeds the bin (10, 10, 10) along x
    """
    dims = tuple(int(d) for d in bin_size)
    if len(dims) != 3:
        raise ValueError(f"bin_size must have 3 dimensions, got {tuple(bin_size)}")
    for s, seq in enumerate(sequences):
        if not isinstance(seq, torch.Tensor) or seq.ndim != 2 or seq.shape[1] != 3:
            shape = list(seq.shape) if isinstance(seq, torch.Tensor) else type(seq).__name__
            raise ValueError(f"sequence {s} has shape {shape}, expected [T, 3]")
        if seq.dtype.is_floating_point or seq.dtype.is_complex or seq.dtype == torch.bool:
            raise ValueError(f"sequence {s} has dtype {seq.dtype}, expected an integer dtype")
        if len(seq) == 0:
            raise ValueError(f"sequence {s} is empty")
        bad = (seq < 1).any(dim=1)
        if bad.any():
            i = int(bad.nonzero()[0])
            raise ValueError(f"sequence {s} item {i}: size {seq[i].tolist()} is not positive")
        over = seq > torch.tensor(dims)
        if over.any():
            i, axis = (int(v) for v in over.nonzero()[0])
            raise ValueError(
                f"sequence {s} item {i}: size {seq[i].tolist()} exceeds the bin {dims} along {'xyz'[axis]}"
            )
