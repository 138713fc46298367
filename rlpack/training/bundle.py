"""Resume bundles: a run folder packed small enough to commit, unpacked to go on with ``--resume``.

Background runs end with the session, and a later session's checkout has no ``runs/``.
A run that should go on commits its bundle: the files ``--resume`` needs, nothing else:

* ``checkpoint.pt.gz``: the loop's ``checkpoint.pt``, gzip-compressed. Lossless, so the
  resumed run is the run that would have gone on (a one-thread run repeats exactly). A
  64x6 cell's checkpoint (network, Adam moments, RL average, an empty prioritized
  replay's segment trees) is 6.5 MB raw and about 4 MiB packed. A packed checkpoint over
  the size limit (the paper's 128x6 net: about 20 MiB) is cut into numbered parts
  ``checkpoint.pt.gz.000``, ``.001``, ... that unpacking joins again;
* ``config.json``, the run's config (the loop checks a resumed config against it);
* ``csv/``, the run's CSV logs (the curves go on in the same files);
* ``network_best.pt``, the network at the run's best held-out score (the checkpoint keeps
  that score, so a resumed run replaces the file only when beaten).

The run's wandb folder and ``network.pt`` (rewritten at the next checkpoint) stay out.
Every file is checked against a size limit (the repository's 5 MiB a file) before any
is written, and written atomically.

Examples:
    >>> import tempfile, pathlib
    >>> from rlpack.training import load_checkpoint, save_checkpoint
    >>> run = pathlib.Path(tempfile.mkdtemp()) / "run"
    >>> save_checkpoint(run / "checkpoint.pt", {"iteration": 3})
    >>> _ = (run / "config.json").write_text("{}")
    >>> bundle = pack_bundle(run, run.parent / "bundle")
    >>> sorted(p.name for p in bundle.iterdir())
    ['checkpoint.pt.gz', 'config.json']
    >>> load_checkpoint(unpack_bundle(bundle, run.parent / "again") / "checkpoint.pt")["iteration"]
    3
"""

from __future__ import annotations

import gzip
import os
import pathlib
from typing import Any

from rlpack.atomic import write_bytes

from .checkpoint import checkpoint_from_bytes

#: the largest file a bundle may hold (the repository's limit for one tracked file)
MAX_FILE_BYTES = 5 * 2**20
#: the packed checkpoint's name inside a bundle (its parts add ``.000``, ``.001``, ...)
PACKED_CHECKPOINT = "checkpoint.pt.gz"


def _part_name(index: int) -> str:
    return f"{PACKED_CHECKPOINT}.{index:03d}"


def _packed_checkpoint(packed: bytes, max_file_bytes: int) -> dict[str, bytes]:
    """The packed checkpoint as one file, or cut into parts of at most ``max_file_bytes``."""
    if len(packed) <= max_file_bytes:
        return {PACKED_CHECKPOINT: packed}
    return {_part_name(i): packed[start:start + max_file_bytes]
            for i, start in enumerate(range(0, len(packed), max_file_bytes))}


def _bundle_files(run_dir: pathlib.Path, max_file_bytes: int) -> dict[str, bytes]:
    """The bundle's files (relative path -> bytes) for ``run_dir``; see the module docstring."""
    checkpoint = run_dir / "checkpoint.pt"
    if not checkpoint.is_file():
        raise FileNotFoundError(f"checkpoint not found: {checkpoint}")
    raw = checkpoint.read_bytes()
    checkpoint_from_bytes(raw, str(checkpoint))  # refuse an unreadable checkpoint, naming it
    config = run_dir / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: not a training run folder")
    packed = gzip.compress(raw, compresslevel=6, mtime=0)
    files = {**_packed_checkpoint(packed, max_file_bytes), "config.json": config.read_bytes()}
    if (run_dir / "network_best.pt").is_file():
        files["network_best.pt"] = (run_dir / "network_best.pt").read_bytes()
    for path in sorted((run_dir / "csv").rglob("*.csv")):
        files[str(path.relative_to(run_dir))] = path.read_bytes()
    return files


def pack_bundle(run_dir: str | os.PathLike, bundle_dir: str | os.PathLike,
                max_file_bytes: int = MAX_FILE_BYTES) -> pathlib.Path:
    """Write ``run_dir``'s resume bundle to ``bundle_dir`` (see the module docstring).

    Returns:
        ``bundle_dir``.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``checkpoint.pt`` or ``config.json``.
        ValueError: the checkpoint does not load, or a bundle file other than the
            checkpoint's parts would be over ``max_file_bytes`` (nothing is written then).
    """
    run_dir, bundle_dir = pathlib.Path(run_dir), pathlib.Path(bundle_dir)
    files = _bundle_files(run_dir, max_file_bytes)
    over = {name: len(data) for name, data in files.items() if len(data) > max_file_bytes}
    if over:
        listed = ", ".join(f"{name} ({size / 2**20:.2f} MiB)" for name, size in over.items())
        raise ValueError(f"the bundle of {run_dir} would hold files over {max_file_bytes / 2**20:.2f} "
                         f"MiB: {listed}; nothing written")
    for name, data in files.items():
        write_bytes(bundle_dir / name, data)
    return bundle_dir


def _packed_bytes(bundle_dir: pathlib.Path) -> bytes:
    """A bundle's packed checkpoint: its one file, or its parts joined in order.

    Raises:
        FileNotFoundError: the bundle has neither.
        ValueError: its parts are not numbered ``000`` up without a gap.
    """
    whole = bundle_dir / PACKED_CHECKPOINT
    if whole.is_file():
        return whole.read_bytes()
    parts = sorted(bundle_dir.glob(f"{PACKED_CHECKPOINT}.[0-9][0-9][0-9]"))
    if not parts:
        raise FileNotFoundError(f"no resume bundle at {bundle_dir}: {whole} is missing")
    expected = [_part_name(i) for i in range(len(parts))]
    if [p.name for p in parts] != expected:
        missing = sorted(set(expected) - {p.name for p in parts})
        raise ValueError(f"{bundle_dir}: the checkpoint's parts are not complete "
                         f"(missing {', '.join(missing) or 'a part before the last'})")
    return b"".join(p.read_bytes() for p in parts)


def _is_packed_checkpoint(name: str) -> bool:
    stem, _, number = name.rpartition(".")
    return name == PACKED_CHECKPOINT or (stem == PACKED_CHECKPOINT and number.isdigit())


def read_bundle_checkpoint(bundle_dir: str | os.PathLike) -> dict[str, Any]:
    """The training checkpoint a bundle holds (one packed file or its parts).

    Raises:
        FileNotFoundError: the bundle has no packed checkpoint.
        ValueError: it is not a readable rlpack checkpoint, or a part is missing.
    """
    bundle_dir = pathlib.Path(bundle_dir)
    return checkpoint_from_bytes(_packed_bytes(bundle_dir), str(bundle_dir / PACKED_CHECKPOINT))


def unpack_bundle(bundle_dir: str | os.PathLike, run_dir: str | os.PathLike) -> pathlib.Path:
    """Restore a bundle as the run folder ``run_dir``, ready for ``--resume``.

    Returns:
        ``run_dir``.

    Raises:
        FileNotFoundError: no bundle at ``bundle_dir``.
        FileExistsError: ``run_dir`` already holds a ``checkpoint.pt`` (a run is never
            overwritten: choose another folder or move it away).
        ValueError: the packed checkpoint does not load.
    """
    bundle_dir, run_dir = pathlib.Path(bundle_dir), pathlib.Path(run_dir)
    if (run_dir / "checkpoint.pt").exists():
        raise FileExistsError(f"{run_dir / 'checkpoint.pt'} exists: unpacking {bundle_dir} would "
                              f"overwrite a run; choose another run folder")
    read_bundle_checkpoint(bundle_dir)  # refuse a missing or corrupt bundle before writing
    for path in sorted(p for p in bundle_dir.rglob("*") if p.is_file()):
        name = str(path.relative_to(bundle_dir))
        if not _is_packed_checkpoint(name):
            write_bytes(run_dir / name, path.read_bytes())
    # the checkpoint last: a folder with a checkpoint.pt is a complete run
    write_bytes(run_dir / "checkpoint.pt", gzip.decompress(_packed_bytes(bundle_dir)))
    return run_dir
