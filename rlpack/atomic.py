"""Atomic file writes: a crash leaves either the old file or the new one, never half.

Every file rlpack writes that a user might rely on (checkpoints, replay data, result
tables, sequence files, plans, pictures) goes through :func:`atomic_open`: the data
is written to a temporary file in the target folder, flushed and fsynced, then moved
over the target with ``os.replace`` (atomic on POSIX and Windows).

Examples:
    >>> import tempfile, os, json
    >>> path = os.path.join(tempfile.mkdtemp(), "out", "result.json")
    >>> write_json(path, {"utilization": 0.61})
    >>> json.load(open(path))["utilization"]
    0.61
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import tempfile
from typing import IO, Any, Iterator, Mapping, Sequence


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; move it into place on success.

    Args:
        path: the final file; its folder is created if missing.
        mode: ``"w"`` (text, UTF-8 by default) or ``"wb"``.
        **kwargs: passed to ``open`` (e.g. ``newline``).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode must be 'w' or 'wb', got {mode!r}")
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        json.dump(obj, f, indent=indent)
        f.write("\n")


def torch_bytes(obj: Any) -> bytes:
    """What ``torch.save`` writes for ``obj`` (to check a file's size before writing it)."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` atomically."""
    import torch

    with atomic_open(path, "wb") as f:
        torch.save(obj, f)


@contextlib.contextmanager
def locked(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock on ``PATH.lock`` (POSIX ``flock``) for a read-merge-write of
    ``path``, so processes merging into one results file side by side lose no rows.

    Examples:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "rows.json")
        >>> with locked(path):
        ...     write_json(path, {"rows": []})
        >>> os.path.exists(path + ".lock")
        True
    """
    import fcntl  # POSIX only: the rest of this module also works on Windows

    lock_path = pathlib.Path(path).with_name(pathlib.Path(path).name + ".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def merge_row(path: str | os.PathLike, row: dict, key: Sequence[str], description: str) -> None:
    """Merge ``row`` into the rows file ``path`` (``{"description": ..., "rows": [...]}``,
    made with ``description`` when absent): a row equal to it on every field of ``key``
    is replaced, others are kept; read, merge and write happen under :func:`locked`, and
    the write is atomic.

    Examples:
        >>> import tempfile, os, json
        >>> path = os.path.join(tempfile.mkdtemp(), "rows.json")
        >>> merge_row(path, {"cell": "a", "x": 1}, ("cell",), "demo")
        >>> merge_row(path, {"cell": "a", "x": 2}, ("cell",), "demo")
        >>> merge_row(path, {"cell": "b", "x": 3}, ("cell",), "demo")
        >>> [r["x"] for r in json.load(open(path))["rows"]]
        [2, 3]
    """
    with locked(path):
        file = pathlib.Path(path)
        doc = json.loads(file.read_text()) if file.exists() else {"description": description,
                                                                   "rows": []}
        doc["rows"] = [r for r in doc["rows"] if any(r.get(k) != row[k] for k in key)] + [row]
        write_json(path, doc)


def write_npz(path: str | os.PathLike, tensors: Mapping[str, Any]) -> None:
    """Write named tensors to a compressed ``.npz`` at ``path`` atomically: exact, each
    array keeps its dtype and shape (:func:`read_npz` reads them back as tensors).

    For data a later run needs that is too large to commit as ``torch.save`` writes it
    (a run's labels, mostly zeros and small integers: a 5.3 MB chunk of search labels
    becomes 0.12 MB).

    Examples:
        >>> import tempfile, os, torch
        >>> path = os.path.join(tempfile.mkdtemp(), "labels.npz")
        >>> write_npz(path, {"action": torch.tensor([3, 1]), "mask": torch.tensor([True, False])})
        >>> read_npz(path)["action"]
        tensor([3, 1])
    """
    import numpy as np
    import torch

    arrays = {}
    for name, tensor in tensors.items():
        if not isinstance(name, str) or not isinstance(tensor, torch.Tensor):
            raise TypeError(f"write_npz takes str names of tensors, got {name!r}: {type(tensor).__name__}")
        if tensor.dtype == torch.bfloat16:
            raise TypeError(f"write_npz: {name!r} is bfloat16, which numpy has no dtype for")
        arrays[name] = tensor.detach().cpu().numpy()
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def read_npz(path: str | os.PathLike) -> dict[str, Any]:
    """The tensors :func:`write_npz` wrote to ``path``, by name."""
    import numpy as np
    import torch

    with np.load(path, allow_pickle=False) as arrays:
        return {name: torch.from_numpy(arrays[name].copy()) for name in arrays.files}
