"""Training data from Ray workers: TorchRL's ``RayCollector``, one ``Collector`` per actor.

:class:`RayCollection` builds a ``torchrl.collectors.distributed.RayCollector`` in
synchronous mode (``sync=True``): each of its ``W`` Ray actors runs a
:class:`WorkerCollector` (a TorchRL ``Collector``) over its own env and policy,
built *in the actor* from the factories ``env_fns[w]`` / ``policy_fns[w]`` (the MCTS
planner holds a ``torch.Generator``, which cannot be pickled; a factory can). One
iteration asks every actor for its ``frames_per_batch / W`` frames and waits for all:

* **what comes back**: each worker's batch without the env's hidden item sequence
  (:data:`HIDDEN_KEYS`; no learner reads it), applied in the worker before sending;
* **merge**: batches ``[n_w, T]`` are stacked in worker order and flattened to
  ``[W * n_w, T]`` (worker 0's rows first), so a run with the same seed and worker
  count sees the same batch whatever order the actors finish in; each worker's
  trajectory ids ``i`` become ``i * W + w`` (unique across workers);
* **weights**: :meth:`RayCollection.update_policy_weights_` puts the learner's policy
  weights into Ray's object store once (``ray.put``) and sends the reference to every
  actor (TorchRL's ``RayWeightUpdater``); an actor runs its calls in order, so the
  next batch is collected with the new weights. The algorithms call it after every
  update (and once before the first batch);
* **prefetch** (``prefetch=True``, ``--prefetch``): as soon as a batch is in, the next
  one is requested, so the workers collect while the learner updates. That batch is
  collected with the weights from before the update (one update of policy lag), and the
  run is as reproducible as a synchronous one: every actor still runs its calls in
  order (``RayCollector(sync=False)`` is not used: it hands over whichever worker
  finishes first). A checkpoint waits for the batch in flight and holds it, so a resumed
  run continues exactly;
* **state**: :meth:`RayCollection.state_dict` is one dict per worker (its env's
  sequence-stream position and random state, its in-flight env rows, trajectory
  counter, torch RNG and the policy's random generators), restored by
  :meth:`RayCollection.load_state_dict` into fresh actors: a resumed run continues
  the same episodes;
* **a lost worker**: an actor whose process ended raises :class:`WorkerLostError`
  (the run stops; the checkpoint written before is untouched, ``--resume`` continues).

:func:`worker_stream_start` gives each worker its own part of the sequence stream.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1")
    >>> [worker_stream_start(env.source, w, 2) for w in range(2)]
    [0, 1099511627776]
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.collectors.weight_update import RayWeightUpdater

from . import WorkerLostError, local_runtime_config, require_ray

__all__ = ["HIDDEN_KEYS", "RayCollection", "WorkerCollector", "drop_hidden", "worker_stream_start"]

#: what a worker does not send back: the env's hidden item sequence, which no learner
#: reads (it is the env's state, ~70% of an ACKTR batch's bytes)
HIDDEN_KEYS = ("sequence", ("next", "sequence"))
#: a generator's stream positions per worker: worker ``w`` plays sequences ``w * 2**40, ...``
GENERATOR_STREAM_STRIDE = 2 ** 40
ENDLESS = 2 ** 62  # RayCollector's total_frames for a run without a frame budget


def worker_stream_start(source: Any, worker: int, workers: int) -> int:
    """First stream position of worker ``worker`` of ``workers``: disjoint sequence ids.

    A generator source (sequence ``i`` = f(seed, i), endless) gives worker ``w``
    positions from ``w * 2**40``; a fixed set of ``S`` sequences gives it the block
    from ``w * S // workers`` (the workers' sequences are distinct until a worker has
    played its block; a set wraps around). Worker 0 starts where a single-process run does.
    """
    if not 0 <= worker < workers:
        raise ValueError(f"worker {worker} of {workers}: need 0 <= worker < workers")
    size = len(source) if hasattr(source, "__len__") else None
    return worker * GENERATOR_STREAM_STRIDE if size is None else worker * size // workers


def drop_hidden(batch: TensorDictBase) -> TensorDictBase:
    """``batch`` without :data:`HIDDEN_KEYS` (a worker's postproc: applied before sending)."""
    return batch.exclude(*HIDDEN_KEYS)


def _generators(module: Any) -> list[torch.Generator]:
    """The ``torch.Generator`` attributes of a policy's modules (e.g. the planner's)."""
    if not isinstance(module, nn.Module):
        return []
    found = [getattr(m, "generator", None) for m in module.modules()]
    return [g for g in found if isinstance(g, torch.Generator)]


class WorkerCollector(Collector):
    """A TorchRL ``Collector`` whose whole worker-side state can be read and restored.

    What a Ray actor runs. Besides ``Collector``'s behaviour it answers
    :meth:`worker_state` / :meth:`load_worker_state` (called remotely by
    :class:`RayCollection`) and :meth:`pid`.
    """

    def worker_state(self) -> dict[str, Any]:
        """Stream position, env random state, in-flight rows, trajectory counter, RNGs."""
        env = self.env
        return {"source_position": int(env.source.position), "env_rng": env.rng.get_state(),
                "rows": self._carrier.exclude("next").clone().to_dict(),
                "traj_pool": self._traj_pool.state_dict(), "torch_rng": torch.get_rng_state(),
                "policy_rngs": [g.get_state() for g in _generators(self.policy)]}

    def load_worker_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`worker_state` (into a worker built with the same factories)."""
        env = self.env
        env.source.position = int(state["source_position"])
        env.rng.set_state(state["env_rng"])
        self._carrier.update(TensorDict(state["rows"], batch_size=self._carrier.batch_size,
                                        device=self._carrier.device))
        self._traj_pool.load_state_dict(state["traj_pool"])
        torch.set_rng_state(state["torch_rng"])
        generators = _generators(self.policy)
        if len(generators) != len(state["policy_rngs"]):
            raise ValueError(f"the worker's policy holds {len(generators)} random generators, "
                             f"the state {len(state['policy_rngs'])}")
        for generator, saved in zip(generators, state["policy_rngs"]):
            generator.set_state(saved)

    def pid(self) -> int:
        """The worker's process id."""
        import os

        return os.getpid()

    def __repr__(self) -> str:  # Ray prefixes the actor's log lines with it: keep it one line
        return f"WorkerCollector(worker={self.worker_idx})"


class _PolicyWeights(RayWeightUpdater):
    """TorchRL's ``RayWeightUpdater`` over the learner's weights, finding the remote
    collectors of the ``RayCollector`` it is registered with."""

    def __init__(self, weights: TensorDictBase):
        super().__init__(policy_weights=weights, remote_collectors=[])

    def register_collector(self, collector: Any) -> None:
        super().register_collector(collector)
        self.remote_collectors = collector.remote_collectors
        self._batches_since_weight_update = [0] * len(self.remote_collectors)

    def _sync_weights_with_worker(self, worker_id: int, server_weights: Any) -> None:
        # as RayWeightUpdater, with the current keyword name (``policy_weights`` is deprecated)
        self.remote_collectors[worker_id].update_policy_weights_.remote(policy_or_weights=server_weights)
        self._batches_since_weight_update[worker_id] = 0


class RayCollection:
    """Collection on ``len(env_fns)`` Ray workers, synchronous or prefetching (module docstring).

    Args:
        env_fns: one env factory per worker (picklable; run in the worker).
        policy_fns: one policy factory per worker (picklable; run in the worker).
        policy: the learner's policy; its weights (``TensorDict.from_module``) are sent
            to the workers, whose policies must have the same structure.
        frames_per_batch: frames of one merged batch (divisible by the worker count).
        address: Ray address to join (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``);
            ``""`` uses a running runtime or starts a local one.
        device: the workers' collector device.
        collector_kwargs: more ``Collector`` arguments for every worker.
        prefetch: request the next batch as soon as one is in (see the module docstring).

    Raises:
        RayNotInstalledError: Ray is not installed.
        ValueError: factories of different counts, or frames not divisible by workers.
    """

    def __init__(self, env_fns: Sequence[Callable], policy_fns: Sequence[Callable], policy: nn.Module,
                 frames_per_batch: int, *, address: str = "", device: str = "cpu",
                 collector_kwargs: dict[str, Any] | None = None, prefetch: bool = False):
        require_ray("--collector ray")
        from torchrl.collectors.distributed import RayCollector

        self.workers = len(env_fns)
        if self.workers < 1 or len(policy_fns) != self.workers:
            raise ValueError(f"need one policy factory per env factory (got {len(env_fns)} env and "
                             f"{len(policy_fns)} policy factories)")
        if frames_per_batch % self.workers:
            raise ValueError(f"frames_per_batch {frames_per_batch} is not divisible by "
                             f"{self.workers} workers")
        remote = {"num_cpus": 1}
        if torch.device(device).type == "cuda":
            remote["num_gpus"] = 1.0 / self.workers
        kwargs = {"auto_register_policy_transforms": False, "postproc": drop_hidden,
                  **(collector_kwargs or {})}
        self.collector = RayCollector(
            list(env_fns), policy_factory=list(policy_fns), frames_per_batch=frames_per_batch,
            total_frames=ENDLESS, device=device, collector_class=WorkerCollector,
            collector_kwargs=[dict(kwargs) for _ in range(self.workers)], sync=True,
            ray_init_config=local_runtime_config(address, self.workers), remote_configs=remote,
            weight_updater=_PolicyWeights(TensorDict.from_module(policy).data))
        self.prefetch = prefetch
        self._iterator: Iterator[TensorDictBase] | None = None
        self._pending: list[Any] | None = None  # prefetch: the requests in flight, one a worker
        self._held: TensorDictBase | None = None  # a batch ``[W, n_w, T]`` fetched, not handed out
        self.update_policy_weights_()

    # ------------------------------------------------------------------ collection
    def __iter__(self) -> Iterator[TensorDictBase]:
        while True:
            yield self.next()

    def next(self) -> TensorDictBase:
        """One merged batch ``[W * n_w, T]``, worker 0's rows first.

        Raises:
            WorkerLostError: a worker's process ended.
        """
        if self._held is not None:
            batch, self._held = self._held, None
        elif self.prefetch:
            batch = self._gather(self._pending or self._request())
        else:
            batch = self._next_synchronous()
        if self.prefetch:  # the workers go on while the learner updates
            self._pending = self._request()
        ids = batch.get(("collector", "traj_ids"), None)
        if ids is not None:  # [W, n_w, T]: i -> i * W + w, unique across workers
            worker = torch.arange(self.workers, device=ids.device).view(-1, *([1] * (ids.dim() - 1)))
            batch.set(("collector", "traj_ids"), ids * self.workers + worker)
        return batch.reshape(-1, *batch.shape[2:])

    def update_policy_weights_(self) -> None:
        """Send the learner's current weights to every worker (applied before its next batch)."""
        self.collector.update_policy_weights_()

    # ------------------------------------------------------------------ state
    def state_dict(self) -> list[dict[str, Any]]:
        """Each worker's :meth:`WorkerCollector.worker_state`, in worker order; with a
        batch in flight (prefetch), it is waited for and each worker's part is kept under
        ``"prefetched"`` (the next :meth:`next` hands it out, here or after a resume)."""
        if self._pending is not None:
            self._held, self._pending = self._gather(self._pending), None
        states = self._call("worker_state")
        if self._held is not None:
            for state, part in zip(states, self._held.unbind(0)):
                state["prefetched"] = {"batch_size": list(part.batch_size), "data": part.to_dict()}
        return states

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Restore :meth:`state_dict` into the workers (same count and factories).

        Raises:
            ValueError: the states are for another number of workers.
        """
        if len(states) != self.workers:
            raise ValueError(f"the checkpoint holds the state of {len(states)} Ray workers, this "
                             f"run has {self.workers}: resume with --workers {len(states)}")
        held = [s.get("prefetched") for s in states]
        self._call("load_worker_state", [{k: v for k, v in s.items() if k != "prefetched"}
                                         for s in states])
        self._pending = None
        self._held = None if held[0] is None else torch.stack(
            [TensorDict(h["data"], batch_size=h["batch_size"]) for h in held])

    def worker_pids(self) -> list[int]:
        """The workers' process ids, in worker order."""
        return self._call("pid")

    def shutdown(self) -> None:
        """Stop the workers (and the local Ray runtime, when this collection started it)."""
        self.collector.shutdown()

    # ------------------------------------------------------------------ internals
    def _next_synchronous(self) -> TensorDictBase:
        """The ``RayCollector``'s next batch ``[W, n_w, T]`` (it asks every worker, waits for all)."""
        ray = require_ray()
        if self._iterator is None:
            self._iterator = iter(self.collector)
        try:
            return next(self._iterator)
        except ray.exceptions.RayActorError as err:
            self._iterator = None
            raise WorkerLostError(self._lost_message(err)) from err

    def _request(self) -> list[Any]:
        """Ask every worker for its next batch (Ray object references, in worker order)."""
        return [c.next.remote() for c in self.collector.remote_collectors]

    def _gather(self, pending: list[Any]) -> TensorDictBase:
        """The requested batches, stacked in worker order: ``[W, n_w, T]``."""
        ray = require_ray()
        try:
            return torch.stack(ray.get(pending))
        except ray.exceptions.RayActorError as err:
            raise WorkerLostError(self._lost_message(err)) from err

    def _call(self, method: str, args: list[Any] | None = None) -> list[Any]:
        """``method`` on every worker (with ``args[w]`` on worker ``w``), results in order."""
        ray = require_ray()
        actors = self.collector.remote_collectors
        try:
            return ray.get([getattr(c, method).remote(*([] if args is None else [args[w]]))
                            for w, c in enumerate(actors)])
        except ray.exceptions.RayActorError as err:
            raise WorkerLostError(self._lost_message(err)) from err

    def _lost_message(self, err: Exception) -> str:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        return (f"a Ray worker of {self.workers} ended mid-run ({type(err).__name__}: {first}); the "
                f"run stops here. Its last checkpoint is intact: run the same command with --resume")
