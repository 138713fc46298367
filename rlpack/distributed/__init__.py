"""Distributed data generation and evaluation on Ray (the optional ``ray`` extra).

* :class:`RayCollection` (:mod:`.collector`): TorchRL's
  ``torchrl.collectors.distributed.RayCollector`` with one
  :class:`WorkerCollector` (a TorchRL ``Collector``) per Ray actor, each building its
  own env and policy from picklable factories; batches merged in worker order; the
  workers' stream positions, in-flight rows and random states as a checkpointable list.
* :func:`evaluate_split` (:mod:`.evaluation`): a data set's sequences split across
  Ray workers, results merged in order (equal to the single-process run for a
  deterministic policy).
* :func:`ray_runtime`: join a cluster at an address, or start a local Ray runtime,
  and shut down only a runtime it started.

Ray is not a dependency of rlpack: ``pip install '.[ray]'`` installs it, and every
entry point here raises :class:`RayNotInstalledError` (saying so) without it.

Examples:
    >>> ray_available() in (True, False)
    True
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["RayCollection", "RayNotInstalledError", "WorkerCollector", "WorkerLostError",
           "evaluate_split", "local_runtime_config", "ray_available", "ray_runtime", "require_ray",
           "worker_stream_start"]

INSTALL_HINT = "pip install '.[ray]' (from the rlpack folder) or pip install 'ray[default]'"


class RayNotInstalledError(ImportError):
    """Ray is needed (``--collector ray``, ``--ray-address``, ``--workers`` > 1) but not installed."""


class WorkerLostError(Exception):
    """A Ray worker's process ended mid-run; the run stops (its last checkpoint is untouched).

    Not a ``RuntimeError``: :func:`rlpack.training.train` reports those raised while
    loading a checkpoint as a checkpoint that does not fit, which this is not."""


def ray_available() -> bool:
    """True when the ``ray`` package can be imported."""
    return importlib.util.find_spec("ray") is not None


def require_ray(what: str = "this") -> Any:
    """The ``ray`` module.

    Raises:
        RayNotInstalledError: Ray is not installed (the message says how to install it).
    """
    if not ray_available():
        raise RayNotInstalledError(f"{what} needs Ray, which is not installed: {INSTALL_HINT}")
    import ray

    return ray


def local_runtime_config(address: str, workers: int) -> dict[str, Any]:
    """``ray.init`` arguments: join ``address`` (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``),
    or with ``""`` start a local runtime with at least ``workers`` CPU slots (no dashboard),
    whose workers run at the caller's priority: Ray's default renices them to 15, so beside
    any other job on the machine (a training run) they would get almost no CPU.

    Examples:
        >>> local_runtime_config("", 2)["_system_config"]
        {'worker_niceness': 0}
    """
    if address:
        return {"address": address}
    return {"num_cpus": max(int(workers), os.cpu_count() or 1), "include_dashboard": False,
            "_system_config": {"worker_niceness": 0}}


@contextlib.contextmanager
def ray_runtime(address: str = "", workers: int = 1) -> Iterator[Any]:
    """Use the running Ray runtime, or join ``address``, or start a local one; yields ``ray``.

    A runtime this call started (or joined) is shut down on exit; one that was already
    running (``ray.init`` called by the caller) is left as it is.

    Raises:
        RayNotInstalledError: Ray is not installed.
    """
    ray = require_ray("a Ray runtime")
    owned = not ray.is_initialized()
    if owned:
        ray.init(**local_runtime_config(address, workers))
    try:
        yield ray
    finally:
        if owned:
            ray.shutdown()


def __getattr__(name: str) -> Any:
    # the collector and evaluation modules import torchrl's Ray pieces: load them on first use
    if name in ("RayCollection", "WorkerCollector", "worker_stream_start"):
        from . import collector

        return getattr(collector, name)
    if name == "evaluate_split":
        from .evaluation import evaluate_split

        return evaluate_split
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
