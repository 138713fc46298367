"""The networks' fast path: bfloat16 autocast with channels-last convolutions, where it pays.

On CPUs with AMX or AVX-512 BF16 units (``lscpu``: ``amx_bf16``, ``avx512_bf16``)
oneDNN runs bfloat16 convolutions several times faster than float32, and faster
again in the channels-last memory layout (measured on this project's 2-core CPU,
batch 512 of 10x10 inputs, 6 conv layers of 64 planes: 4.5x for forward + backward,
9x for inference). CUDA GPUs with bfloat16 support gain as well. Elsewhere the
float32 path is the fast one, so :func:`resolve_precision` picks per device. On a CPU
the float32 path keeps the channels-last layout, which oneDNN runs faster there too
(AVX2-only AMD EPYC, one thread, 64x6 net: 1.4x for forward + backward, 1.6x forward).

The weights stay float32 (the optimiser's master copy); only the forward pass runs
in bfloat16 under :func:`torch.autocast`, and the networks return float32 outputs
(see :meth:`rlpack.models.PackingNet.set_precision`).

Examples:
    >>> resolve_precision("float32", "cpu") is None
    True
    >>> resolve_precision("bfloat16", "cpu")
    torch.bfloat16
    >>> resolve_precision("auto", "cpu") in (None, torch.bfloat16)
    True
"""

from __future__ import annotations

import functools
import pathlib

import torch

__all__ = ["PRECISIONS", "bf16_is_fast", "cpu_bf16_flags", "resolve_precision"]

PRECISIONS = ("auto", "float32", "bfloat16")
_CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.lru_cache(maxsize=None)
def _cpu_flags() -> frozenset[str]:
    try:
        text = pathlib.Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: no flags known, so no fast path claimed
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def cpu_bf16_flags() -> frozenset[str]:
    """The bfloat16 units this CPU reports (of ``amx_bf16``, ``avx512_bf16``)."""
    return _cpu_flags() & frozenset(_CPU_BF16_FLAGS)


def bf16_is_fast(device: str | torch.device = "cpu") -> bool:
    """Whether bfloat16 convolutions beat float32 on ``device``.

    CPU: the CPU reports AMX-BF16 or AVX-512 BF16 and torch has oneDNN. CUDA: the
    GPU supports bfloat16 (Ampere and later). Anything else: False.
    """
    device = torch.device(device)
    if device.type == "cpu":
        return torch.backends.mkldnn.is_available() and bool(cpu_bf16_flags())
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return False


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> torch.dtype | None:
    """The autocast dtype for a precision setting: ``None`` means plain float32.

    Args:
        precision: ``"auto"`` (bfloat16 where :func:`bf16_is_fast`, else float32),
            ``"float32"`` or ``"bfloat16"`` (forced, even where it is slow).
        device: where the network runs.

    Raises:
        ValueError: on an unknown setting.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return torch.bfloat16 if bf16_is_fast(device) else None
    return torch.bfloat16 if precision == "bfloat16" else None
