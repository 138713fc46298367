"""Resume bundles: a run folder packed small enough to commit, unpacked to go on with ``--resume``.

Background runs end with the session, and a later session's checkout has no ``runs/``.
A run that should go on commits its bundle: the files ``--resume`` needs, nothing else:

* ``checkpoint.pt.gz``: the loop's ``checkpoint.pt``, gzip-compressed. Lossless, so the
  resumed run is the run that would have gone on (a one-thread run repeats exactly). A
  64x6 cell's checkpoint (network, Adam moments, RL average, an empty prioritized
  replay's segment trees) is 6.5 MB raw and about 4 MiB packed;
* ``config.json``, the run's config (the loop checks a resumed config against it);
* ``csv/``, the run's CSV logs (the curves go on in the same files);
* ``network_best.pt``, the network at the run's best held-out score (the checkpoint keeps
  that score, so a resumed run replaces the file only when beaten).

The run's wandb folder and ``network.pt`` (rewritten at the next checkpoint) stay out.
A file over the size limit (the repository's 5 MiB a file; the paper's 128x6 net is 6 MB
alone, its packed checkpoint about 17 MiB) is written as numbered parts ``NAME.000``,
``NAME.001``, ... that unpacking joins again. Every file is written atomically.

A lighter way on, when a run's bundle is too large to commit (the paper's 128x6 net's is
about 23 MiB): :func:`pack_start` stores the run's network file with its weights in
bfloat16 (a 128x6 net in 3 MB), the ``--init-network`` of a run that goes on with a fresh
optimizer and average (as a run's RL stage starts after its supervised stage).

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
import re
from typing import Any

import torch

from rlpack.atomic import torch_bytes, write_bytes

from .checkpoint import checkpoint_from_bytes

#: the largest file a bundle may hold (the repository's limit for one tracked file)
MAX_FILE_BYTES = 5 * 2**20
#: the packed checkpoint's name inside a bundle
PACKED_CHECKPOINT = "checkpoint.pt.gz"
_PART = re.compile(r"^(?P<name>.+)\.(?P<index>[0-9]{3})$")  # NAME.000, NAME.001, ...


def _split(name: str, data: bytes, max_file_bytes: int) -> dict[str, bytes]:
    """One bundle file as itself, or cut into parts ``NAME.000``, ... of at most ``max_file_bytes``."""
    if len(data) <= max_file_bytes:
        return {name: data}
    starts = range(0, len(data), max_file_bytes)
    if len(starts) > 1000:
        raise ValueError(f"{name} ({len(data) / 2**20:.1f} MiB) would need over 1000 parts of "
                         f"{max_file_bytes} bytes; nothing written")
    return {f"{name}.{i:03d}": data[start:start + max_file_bytes] for i, start in enumerate(starts)}


def _bundle_files(run_dir: pathlib.Path) -> dict[str, bytes]:
    """The bundle's files (relative path -> bytes, before any is cut into parts) for
    ``run_dir``; see the module docstring."""
    checkpoint = run_dir / "checkpoint.pt"
    if not checkpoint.is_file():
        raise FileNotFoundError(f"checkpoint not found: {checkpoint}")
    raw = checkpoint.read_bytes()
    checkpoint_from_bytes(raw, str(checkpoint))  # refuse an unreadable checkpoint, naming it
    config = run_dir / "config.json"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} has no config.json: not a training run folder")
    files = {PACKED_CHECKPOINT: gzip.compress(raw, compresslevel=6, mtime=0),
             "config.json": config.read_bytes()}
    if (run_dir / "network_best.pt").is_file():
        files["network_best.pt"] = (run_dir / "network_best.pt").read_bytes()
    for path in sorted((run_dir / "csv").rglob("*.csv")):
        files[path.relative_to(run_dir).as_posix()] = path.read_bytes()
    return files


def pack_bundle(run_dir: str | os.PathLike, bundle_dir: str | os.PathLike,
                max_file_bytes: int = MAX_FILE_BYTES) -> pathlib.Path:
    """Write ``run_dir``'s resume bundle to ``bundle_dir`` (see the module docstring);
    a file over ``max_file_bytes`` is written as numbered parts ``NAME.000``, ``NAME.001``, ...

    Returns:
        ``bundle_dir``.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``checkpoint.pt`` or ``config.json``.
        ValueError: the checkpoint does not load (nothing is written then).
    """
    run_dir, bundle_dir = pathlib.Path(run_dir), pathlib.Path(bundle_dir)
    if max_file_bytes < 1:
        raise ValueError(f"max_file_bytes must be >= 1, got {max_file_bytes!r}")
    files = {}
    for name, data in _bundle_files(run_dir).items():
        files.update(_split(name, data, max_file_bytes))
    for name, data in files.items():
        write_bytes(bundle_dir / name, data)
    return bundle_dir


def _bundle_contents(bundle_dir: pathlib.Path) -> dict[str, list[pathlib.Path]]:
    """A bundle's files by name: each the one path holding it, or its parts in order.

    Raises:
        FileNotFoundError: the bundle holds no packed checkpoint.
        ValueError: a file's parts are not numbered ``000`` up without a gap.
    """
    groups: dict[str, dict[int, pathlib.Path]] = {}
    for path in sorted(p for p in bundle_dir.rglob("*") if p.is_file()):
        name = path.relative_to(bundle_dir).as_posix()
        part = _PART.match(name)
        if part:
            groups.setdefault(part["name"], {})[int(part["index"])] = path
        else:
            groups.setdefault(name, {})[-1] = path
    contents = {}
    for name, paths in groups.items():
        if -1 in paths:
            if len(paths) > 1:
                raise ValueError(f"{bundle_dir}: {name} is there whole and in parts; remove one")
            contents[name] = [paths[-1]]
            continue
        missing = [f"{name}.{i:03d}" for i in range(max(paths) + 1) if i not in paths]
        if missing:
            raise ValueError(f"{bundle_dir}: the parts of {name} are not complete "
                             f"(missing {', '.join(missing)})")
        contents[name] = [paths[i] for i in sorted(paths)]
    if PACKED_CHECKPOINT not in contents:
        raise FileNotFoundError(f"no resume bundle at {bundle_dir}: "
                                f"{bundle_dir / PACKED_CHECKPOINT} is missing")
    return contents


def _joined(paths: list[pathlib.Path]) -> bytes:
    return b"".join(p.read_bytes() for p in paths)


def read_bundle_checkpoint(bundle_dir: str | os.PathLike) -> dict[str, Any]:
    """The training checkpoint a bundle holds (one packed file or its parts).

    Raises:
        FileNotFoundError: the bundle has no packed checkpoint.
        ValueError: it is not a readable rlpack checkpoint, or a part is missing.
    """
    bundle_dir = pathlib.Path(bundle_dir)
    packed = _joined(_bundle_contents(bundle_dir)[PACKED_CHECKPOINT])
    return checkpoint_from_bytes(packed, str(bundle_dir / PACKED_CHECKPOINT))


def unpack_bundle(bundle_dir: str | os.PathLike, run_dir: str | os.PathLike) -> pathlib.Path:
    """Restore a bundle as the run folder ``run_dir``, ready for ``--resume``.

    Returns:
        ``run_dir``.

    Raises:
        FileNotFoundError: no bundle at ``bundle_dir``.
        FileExistsError: ``run_dir`` already holds a ``checkpoint.pt`` (a run is never
            overwritten: choose another folder or move it away).
        ValueError: the packed checkpoint does not load, or a file's parts are incomplete.
    """
    bundle_dir, run_dir = pathlib.Path(bundle_dir), pathlib.Path(run_dir)
    if (run_dir / "checkpoint.pt").exists():
        raise FileExistsError(f"{run_dir / 'checkpoint.pt'} exists: unpacking {bundle_dir} would "
                              f"overwrite a run; choose another run folder")
    contents = _bundle_contents(bundle_dir)  # refuse a missing or incomplete bundle ...
    packed = _joined(contents[PACKED_CHECKPOINT])
    checkpoint_from_bytes(packed, str(bundle_dir / PACKED_CHECKPOINT))  # ... or a corrupt one
    for name, paths in contents.items():
        if name != PACKED_CHECKPOINT:
            write_bytes(run_dir / name, _joined(paths))
    # the checkpoint last: a folder with a checkpoint.pt is a complete run
    write_bytes(run_dir / "checkpoint.pt", gzip.decompress(packed))
    return run_dir


def pack_start(network_file: str | os.PathLike, out: str | os.PathLike,
               dtype: torch.dtype = torch.bfloat16, max_file_bytes: int = MAX_FILE_BYTES) -> pathlib.Path:
    """Write ``network_file`` (a run's ``network.pt`` or ``network_best.pt``) to ``out``
    with its floating-point weights in ``dtype``: a start for ``--init-network``, which
    loads it into a float32 network.

    Returns:
        ``out``.

    Raises:
        FileNotFoundError, CheckpointError: ``network_file`` is not a network file.
        ValueError: the file would be over ``max_file_bytes`` (nothing is written then).
    """
    from rlpack.models.checkpoint import compact_network
    from rlpack.models.checkpoint import load_checkpoint as load_network_file

    raw = torch_bytes(compact_network(load_network_file(network_file), dtype))
    if len(raw) > max_file_bytes:
        raise ValueError(f"{network_file} in {dtype} is {len(raw) / 2**20:.2f} MiB, over "
                         f"{max_file_bytes / 2**20:.2f} MiB; nothing written")
    out = pathlib.Path(out)
    write_bytes(out, raw)
    return out
