"""Checks the recipes run on their options before any work, so a bad flag fails in a second.

Examples:
    >>> check_device("cpu")
    'cpu'
    >>> check_device("gpu")
    Traceback (most recent call last):
    ...
    ValueError: --device 'gpu' is not a torch device (e.g. cpu, cuda, cuda:1)
"""

from __future__ import annotations

import os
import pathlib

import torch

__all__ = ["check_device", "check_output_dir", "optional_path"]


def check_device(device: str, flag: str = "--device") -> str:
    """``device`` if torch can use it here.

    Raises:
        ValueError: not a device name, or a CUDA (or MPS) device this machine lacks.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"{flag} {device!r} is not a torch device (e.g. cpu, cuda, cuda:1)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{flag} {device!r}: no CUDA GPU is available here (torch "
                             f"{torch.__version__}, CUDA build {torch.version.cuda}); use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"{flag} {device!r}: this machine has {torch.cuda.device_count()} CUDA "
                             f"device(s), numbered from 0")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{flag} {device!r}: MPS is not available here; use --device cpu")
    return device


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> pathlib.Path:
    """``path`` as a folder to write into: it may exist as a folder, never as a file.

    Raises:
        FileExistsError: ``path`` (or a folder above it) is an existing file.
    """
    path = pathlib.Path(path)
    for part in (path, *path.parents):
        if part.exists() and not part.is_dir():
            raise FileExistsError(f"{flag} {str(path)!r}: {str(part)!r} is an existing file, not a "
                                  f"folder; give a folder for the outputs")
    return path


def optional_path(text: str) -> pathlib.Path | None:
    """An argparse ``type`` for a results file that may be switched off: ``''`` is None.

    (``pathlib.Path('')`` is ``.``, a folder, so ``--out ''`` needs this to mean "none".)

    Examples:
        >>> optional_path("docs/x.json"), optional_path("")
        (PosixPath('docs/x.json'), None)
    """
    return pathlib.Path(text) if text else None
