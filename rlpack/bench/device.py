"""What the benchmarks share about devices: the checked ``--device`` and what to record.

Every benchmark takes ``--device`` (default ``cpu``); :func:`bench_device` checks it
before any work (:func:`rlpack.cli.check_device`: ``--device cuda`` without a GPU is a
named error, the parser's exit 2), :func:`device_info` is what a result file records about it, and
:func:`synchronize` makes a timing include the device's queued work.

Examples:
    >>> bench_device(argparse.ArgumentParser(), "cpu")
    device(type='cpu')
    >>> sorted(device_info("cpu"))
    ['cuda', 'device', 'device_name', 'torch']
"""

from __future__ import annotations

import argparse
import platform

import torch

from rlpack.cli import check_device


def bench_device(parser: argparse.ArgumentParser, device: str) -> torch.device:
    """``device`` as a ``torch.device``, after :func:`rlpack.cli.check_device`.

    Raises:
        SystemExit: ``parser.error`` naming the device: not a device name, or a CUDA
            device this machine lacks.
    """
    try:
        return torch.device(check_device(device))
    except ValueError as error:
        parser.error(str(error))


def device_info(device: str | torch.device) -> dict:
    """The device's name and the torch / CUDA versions (``cuda`` is None on a CPU-only build)."""
    dev = torch.device(device)
    info = {"device": str(dev), "torch": torch.__version__, "cuda": torch.version.cuda}
    if dev.type == "cuda":
        info["device_name"] = torch.cuda.get_device_name(dev)
    else:
        info["device_name"] = platform.processor() or platform.machine()
    return info


def synchronize(device: str | torch.device) -> None:
    """Wait for ``device``'s queued work (nothing to wait for on the CPU)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
