"""Evaluation split across Ray workers: one data set's sequences in ``workers`` parts.

:func:`evaluate_split` cuts the data set into ``workers`` contiguous parts (sizes
differing by at most one), runs :func:`rlpack.evaluation.evaluate` on each part as a
Ray task (one CPU each), and joins the parts in order: per-sequence numbers, placement
records and the config are those of the single-process run. Each row of the batched
evaluation env is played independently, so for a deterministic policy (the heuristics,
the greedy network) the results are identical to ``evaluate`` on the whole set; a
search policy draws its random numbers per batch, so its split run is another sample.

A policy is given by name and arguments (a checkpoint path must exist on every node);
``wall_time`` is the split run's wall time (not the sum of the parts').

Examples:
    >>> from rlpack.evaluation import load_dataset
    >>> [p.indices for p in split_dataset(load_dataset("cut1", first=1, num=5), 2)]
    [[1, 2, 3], [4, 5]]
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import torch

from rlpack.evaluation import Dataset, EvaluationResult, evaluate, set_threads

from . import ray_runtime, require_ray

__all__ = ["evaluate_split", "join_results", "split_dataset"]


def split_dataset(dataset: Dataset, parts: int) -> list[Dataset]:
    """``dataset`` in ``min(parts, len)`` contiguous parts, in order, sizes within one."""
    if parts < 1:
        raise ValueError(f"parts must be >= 1, got {parts!r}")
    bounds = torch.tensor_split(torch.arange(len(dataset)), min(parts, max(len(dataset), 1)))
    return [dataclasses.replace(dataset, indices=dataset.indices[int(b[0]):int(b[-1]) + 1],
                                sequences=dataset.sequences[int(b[0]):int(b[-1]) + 1])
            for b in bounds if len(b)]


def join_results(parts: list[EvaluationResult], wall_time: float) -> EvaluationResult:
    """The parts' results as one, in order (config of the whole: ``first`` and ``num``)."""
    config = {**parts[0].config, "num": sum(len(p.packed_items) for p in parts)}
    return EvaluationResult(config, torch.cat([p.sequence_index for p in parts]),
                            torch.cat([p.packed_items for p in parts]),
                            torch.cat([p.utilization for p in parts]),
                            [e for p in parts for e in p.episodes], wall_time,
                            oracle=any(p.oracle for p in parts))


def evaluate_split(policy: str, dataset: Dataset, workers: int, *, address: str = "",
                   **kwargs: Any) -> EvaluationResult:
    """:func:`rlpack.evaluation.evaluate` of ``policy`` on ``dataset`` split across Ray workers.

    Args:
        policy: a policy name (:func:`rlpack.policies.make_policy`); its arguments go in
            ``policy_kwargs``.
        dataset: the sequences.
        workers: Ray tasks (parts of the data set), one CPU each; 1 with no ``address``:
            nothing to split, ``evaluate`` here (no Ray needed).
        address: Ray address to join; ``""`` uses a running runtime or starts a local one.
        **kwargs: :func:`~rlpack.evaluation.evaluate`'s keyword arguments (``progress``
            is ignored across workers).

    Raises:
        RayNotInstalledError: Ray is not installed (and Ray is needed).
        ValueError: ``policy`` is not a name.
    """
    if not isinstance(policy, str):
        raise ValueError(f"evaluate_split takes a policy name (built in each worker), got "
                         f"{type(policy).__name__}")
    if workers == 1 and not address:
        return evaluate(policy, dataset, **kwargs)
    ray = require_ray("--workers / --ray-address")
    kwargs.pop("progress", None)
    start = time.perf_counter()
    with ray_runtime(address, workers):
        task = ray.remote(num_cpus=1)(_evaluate_part)
        parts = ray.get([task.remote(policy, part, kwargs) for part in split_dataset(dataset, workers)])
    return join_results(parts, time.perf_counter() - start)


def _evaluate_part(policy: str, dataset: Dataset, kwargs: dict[str, Any]) -> EvaluationResult:
    """One Ray task: ``evaluate`` on one part, with one torch (and numba) thread."""
    set_threads(1)
    return evaluate(policy, dataset, **kwargs)
