"""Atomic checkpoints and RNG state capture, so a killed run resumes where it was.

A checkpoint is one ``torch.save`` of a plain dict (networks, optimizer, schedule,
replay buffer state, RNG states, counters, config) of tensors, numbers and strings; it
is read with ``torch.load(weights_only=True)`` (torchrl's replay segment trees and the
numpy arrays inside them allowed), so a planted file cannot run code. It is written to a temporary
file in the same folder, flushed to disk, then renamed over the old one, so a crash
at any moment leaves either the old or the new checkpoint, never half of one.

Examples:
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "ckpt.pt")
    >>> save_checkpoint(path, {"step": 3, "rng": rng_state()})
    >>> load_checkpoint(path)["step"]
    3
"""

from __future__ import annotations

import gzip
import io
import os
import pathlib
import random
from typing import Any, Callable

import numpy as np
import torch

from rlpack.atomic import torch_save

GZIP_MAGIC = b"\x1f\x8b"  # the first two bytes of a gzip file


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (temp file, fsync, rename)."""
    torch_save(state, path)


def _safe_globals() -> list:
    """What a checkpoint may hold besides tensors, numbers, strings and containers: numpy
    arrays and dtypes (inside torchrl's prioritized-replay segment trees) and those trees."""
    multiarray = getattr(np, "_core", None) or np.core  # numpy 2 / numpy 1
    allowed = [multiarray.multiarray._reconstruct, np.ndarray, np.dtype]
    allowed += sorted({type(np.dtype(t)) for t in (np.float32, np.float64, np.int64, np.int32,
                                                   np.uint32, np.uint8, np.bool_)}, key=str)
    try:
        from torchrl import _torchrl

        allowed += [getattr(_torchrl, name) for name in dir(_torchrl) if "SegmentTree" in name]
    except ImportError:  # torchrl built without its C++ extension: no trees to load
        pass
    return allowed


def safe_load(path: str | os.PathLike | io.BytesIO, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(path, weights_only=True)`` with :func:`_safe_globals` allowed: a file
    that would run code (any other pickled global) is refused, never executed."""
    with torch.serialization.safe_globals(_safe_globals()):
        return torch.load(path, map_location=map_location, weights_only=True)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`, with ``weights_only=True``
    (gzip-compressed too, as a resume bundle holds it: ``rlpack.training.bundle``).

    Raises:
        FileNotFoundError: naming the path, when it does not exist.
        ValueError: naming the path, when the file is not a readable checkpoint, or it
            holds anything that would run code when unpickled.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    with open(path, "rb") as f:
        packed = f.read(2) == GZIP_MAGIC
    if packed:
        return checkpoint_from_bytes(path.read_bytes(), str(path), map_location)
    return _checked(lambda: safe_load(path, map_location), str(path))


def checkpoint_from_bytes(data: bytes, name: str, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """:func:`load_checkpoint` of a checkpoint's bytes, raw or gzip-compressed (a resume
    bundle's); ``name`` says where they came from in an error.

    Raises:
        ValueError: the bytes are not a readable checkpoint (as :func:`load_checkpoint`).
    """
    def load() -> Any:
        raw = gzip.decompress(data) if data[:2] == GZIP_MAGIC else data
        return safe_load(io.BytesIO(raw), map_location)

    return _checked(load, name)


def _checked(load: Callable[[], Any], name: str) -> dict[str, Any]:
    """``load()``, any failure (or a non-dict) reported as a ValueError naming ``name``."""
    try:
        state = load()
    except Exception as exc:  # noqa: BLE001 - any unpickling error means a corrupt or foreign file
        reason = (str(exc).splitlines() or [""])[0]
        raise ValueError(f"{name} is not a readable rlpack checkpoint ({type(exc).__name__}: {reason}); "
                         f"it is loaded with weights_only=True, so it may hold only tensors, numbers, "
                         f"strings and containers of them") from exc
    if not isinstance(state, dict):
        raise ValueError(f"{name} is not an rlpack checkpoint (holds a {type(state).__name__}, not a dict)")
    return state


def rng_state() -> dict[str, Any]:
    """The global RNG states of python, numpy and torch (and CUDA where present), as
    tensors, numbers and strings only (so the checkpoint loads with ``weights_only=True``)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    numpy_state = {"name": str(name), "keys": torch.from_numpy(keys.astype(np.int64)),
                   "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}
    state = {"python": random.getstate(), "numpy": numpy_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured."""
    random.setstate(tuple(v if not isinstance(v, list) else tuple(v) for v in state["python"]))
    numpy_state = state["numpy"]
    if isinstance(numpy_state, dict):
        numpy_state = (numpy_state["name"], numpy_state["keys"].numpy().astype(np.uint32),
                       numpy_state["pos"], numpy_state["has_gauss"], numpy_state["cached_gaussian"])
    np.random.set_state(numpy_state)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
