"""What the model-free algorithms share: config, env, network, collector, evaluation, checkpoint state.

PPO, A2C and ACKTR differ only in how they turn a collected batch into a network
update. Everything else lives here, in :class:`ActorCriticAlgorithm`:

* the training env: one batched :class:`~rlpack.envs.PackingEnv` of ``num_envs`` rows
  on the ``data`` sequences (a generator name or a sequence file);
* the network: a :class:`~rlpack.models.PackingNet` (``net_width`` x ``net_depth``
  3x3 convs, one shared trunk by default, unbounded value) wrapped by
  :func:`~rlpack.models.make_actor_critic` into a ``ProbabilisticActor`` with a
  ``MaskedCategorical`` over the flat action and a ``ValueOperator``;
* data: a TorchRL ``Collector`` of ``num_envs * rollout_steps`` frames per iteration
  (it resets finished rows through the env's partial ``_reset``), batches of shape
  ``[num_envs, rollout_steps]``, then ``GAE`` (``gae_lambda=1`` gives n-step returns
  bootstrapped with the critic at the rollout's end);
* the held-out evaluation: the network alone, greedy, non-oracle, on ``eval_num``
  sequences of ``eval_data`` (generated with ``eval_seed``, never the training seed);
* checkpoint state: network, optimizer, counters, the last-100-episodes window, the
  env's sequence counter and generator, and the collector's in-flight env rows, so a
  resumed run continues the very same episodes.

Examples:
    >>> from rlpack.algorithms.common import ModelFreeConfig, make_env
    >>> cfg = ModelFreeConfig(bin_size=(4, 4, 4), size_range=(1, 2), num_envs=2)
    >>> make_env(cfg).batch_size
    torch.Size([2])
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math
import os
import pathlib
import time
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.objectives.value import GAE

from rlpack.data import GENERATORS, find_zhao, make_sequences, resolve_size_range
from rlpack.envs import PackingEnv
from rlpack.evaluation import Dataset, evaluate, load_dataset
from rlpack.models import (EnvShape, NetConfig, NetworkPolicy, PackingNet, load_checkpoint,
                           make_actor_critic, save_checkpoint)
from rlpack.training import CommonConfig
from rlpack.training.config import collector_problems
from rlpack.training.loop import Algorithm

__all__ = ["ActorCriticAlgorithm", "EpisodeWindow", "ModelFreeConfig", "env_settings", "make_env",
           "make_eval_set", "make_network", "worker_env"]

WORKER_SEED_STRIDE = 7919  # worker w of a multi / ray collector seeds torch with seed + this * w


@dataclass
class ModelFreeConfig(CommonConfig):
    """Shared by PPO, A2C and ACKTR: rollout length, returns, loss weights, env extras."""

    rollout_steps: int = 5  # env steps per env per iteration; frames/iteration = num_envs * this
    gamma: float = 1.0  # episodes are short and the return is the utilisation: no discount
    gae_lambda: float = 1.0  # 1 = n-step returns bootstrapped at the rollout's end
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.5  # gradient-norm clip; 0 = none
    shared_trunk: bool = True  # one conv trunk for policy and value (actor-critic)
    # item sides of the generators (training and eval); None: scaled to the bin, resolved
    # here (rlpack.data.resolve_size_range: 2..5 at 10, 4..10 at 20, 6..16 at 32)
    size_range: tuple[int, int] | None = None
    sequence_length: int = 100  # items per RS sequence
    eval_seed: int = 1_000_003  # generator seed of the held-out set (never the training seed)
    threads: int = 1  # torch threads the recipe sets; 0 = torch's default (1: fastest on a busy CPU)

    def __post_init__(self) -> None:
        self.size_range = resolve_size_range(self.size_range, self.bin_size)
        checks = [  # (field, requirement, ok)
            ("rollout_steps", ">= 1", self.rollout_steps >= 1),
            ("num_envs", ">= 1", self.num_envs >= 1),
            ("gamma", "in (0, 1]", 0 < self.gamma <= 1),
            ("gae_lambda", "in [0, 1]", 0 <= self.gae_lambda <= 1),
            ("entropy_coef", ">= 0", self.entropy_coef >= 0),
            ("value_coef", ">= 0", self.value_coef >= 0),
            ("max_grad_norm", ">= 0", self.max_grad_norm >= 0),
            ("threads", ">= 0", self.threads >= 0),
            ("eval_num", ">= 1", self.eval_num >= 1),
        ]
        bad = [f"{name} {need} (got {getattr(self, name)!r})" for name, need, ok in checks if not ok]
        bad += collector_problems(self)
        if bad:
            raise ValueError(f"{type(self).__name__}: need " + "; ".join(bad))
        if self.eval_data == self.data and self.data in GENERATORS and self.eval_seed == self.seed:
            raise ValueError(f"eval_seed ({self.eval_seed}) equals the training seed: the held-out "
                             f"{self.data!r} sequences would be training sequences")


# ------------------------------------------------------------------------------ building
def _sequence_file(data: str) -> pathlib.Path:
    path = find_zhao(data.split(":", 1)[1]) if data.startswith("zhao:") else pathlib.Path(data)
    if not path.is_file():
        raise FileNotFoundError(f"data {data!r}: no such file {path} (give a generator name "
                                f"{sorted(GENERATORS)}, 'zhao:cut1|cut2|rs' or a sequence file)")
    return path


def env_settings(cfg: ModelFreeConfig) -> dict[str, Any]:
    """The :class:`~rlpack.envs.PackingEnv` settings of ``cfg`` besides rows, seed and items:
    bin, b, k, lookahead, rules, device."""
    return dict(bin_size=cfg.bin_size, buffer_size=cfg.buffer_size, rotations=cfg.rotations,
                lookahead=cfg.lookahead, rules=cfg.rules, device=cfg.device)


def make_env(cfg: ModelFreeConfig, num_envs: int | None = None, seed: int | None = None) -> PackingEnv:
    """The training env of ``cfg``: ``num_envs`` rows on the ``data`` sequences.

    Args:
        cfg: the config (bin, b, k, lookahead, rules, data, size range, device).
        num_envs: rows (default ``cfg.num_envs``).
        seed: generator seed (default ``cfg.seed``).

    Raises:
        FileNotFoundError: ``data`` is neither a generator name nor an existing file.

    Examples:
        >>> env = make_env(ModelFreeConfig(data="cut2", num_envs=3))
        >>> env.reset()["height_map"].shape
        torch.Size([3, 10, 10])
    """
    kwargs = dict(batch_size=num_envs or cfg.num_envs, seed=cfg.seed if seed is None else seed,
                  **env_settings(cfg))
    if cfg.data in GENERATORS:
        return PackingEnv(generator=cfg.data, size_range=cfg.size_range,
                          sequence_length=cfg.sequence_length, **kwargs)
    return PackingEnv(sequences=_sequence_file(cfg.data), **kwargs)


def worker_env(cfg: CommonConfig, worker: int) -> PackingEnv:
    """Worker ``worker``'s env for ``collector`` multi / ray, built in the worker.

    ``num_envs // workers`` rows on the training seed's stream, from the worker's own
    position (:func:`rlpack.distributed.collector.worker_stream_start`: generated
    sequences ``worker * 2**40, ...``, so no two workers play the same sequence and
    worker 0 plays what a single-process run plays); the worker's torch RNG (the
    actor-critic policies sample with it) is seeded ``seed + 7919 * worker`` and
    ``cfg.threads`` applied.
    """
    from rlpack.distributed.collector import worker_stream_start

    if getattr(cfg, "threads", 0):
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed + WORKER_SEED_STRIDE * worker)
    env = make_env(cfg, num_envs=cfg.num_envs // cfg.workers)
    env.source.position = worker_stream_start(env.source, worker, cfg.workers)
    return env


def _worker_actor(cfg: ModelFreeConfig, worker: int):
    """Worker ``worker``'s actor (its weights come from the learner before any batch)."""
    return make_actor_critic(make_network(make_env(cfg, num_envs=1), cfg))[0]


def make_eval_set(cfg: ModelFreeConfig) -> Dataset:
    """The held-out sequences: ``eval_num`` of ``eval_data``.

    A generator name gives sequences ``0 .. eval_num-1`` of seed ``eval_seed`` (with
    the config's size range); ``zhao:NAME`` gives that file's sequences from index 1
    (the paper's protocol); another path gives its first ``eval_num`` sequences.

    Examples:
        >>> d = make_eval_set(ModelFreeConfig(eval_data="rs", eval_num=3))
        >>> len(d), d.seed
        (3, 1000003)
    """
    if cfg.eval_data in GENERATORS:
        seqs = make_sequences(cfg.eval_data, cfg.eval_num, seed=cfg.eval_seed, bin_size=cfg.bin_size,
                              size_range=cfg.size_range, length=cfg.sequence_length)
        return Dataset(cfg.eval_data, list(range(cfg.eval_num)), seqs, cfg.eval_data, cfg.eval_seed)
    first = 1 if cfg.eval_data.startswith("zhao:") else 0
    return load_dataset(cfg.eval_data, first, cfg.eval_num, bin_size=cfg.bin_size)


def make_network(env: PackingEnv, cfg: ModelFreeConfig) -> PackingNet:
    """The actor-critic network: ``net_width`` x ``net_depth`` convs, unbounded value.

    Float32, in the conv layout :meth:`~rlpack.models.PackingNet.set_precision` picks for
    the device (channels-last on a CPU: oneDNN's faster kernels; K-FAC's steps do not
    depend on the layout, ``tests/test_kfac.py``).

    Examples:
        >>> cfg = ModelFreeConfig(bin_size=(4, 4, 4), size_range=(1, 2), net_width=8, net_depth=2)
        >>> make_network(make_env(cfg), cfg).config
        NetConfig(width=8, depth=2, shared_trunk=True, value_tanh=False, value_head='linear', mask_planes=False)
    """
    config = NetConfig(width=cfg.net_width, depth=cfg.net_depth, shared_trunk=cfg.shared_trunk,
                       value_tanh=False)
    return PackingNet(EnvShape.from_env(env), config).to(cfg.device).set_precision(None)


def total_loss(losses: TensorDictBase) -> Tensor:
    """Sum of a TorchRL loss output's ``loss_*`` entries."""
    return sum(v for k, v in losses.items() if k.startswith("loss_"))


def loss_metrics(losses: TensorDictBase) -> dict[str, float]:
    """Every scalar entry of a TorchRL loss output as a float, plus their ``loss`` total."""
    out = {k: float(v.detach().mean()) for k, v in losses.items() if v.numel() >= 1}
    out["loss"] = float(total_loss(losses).detach())
    return out


# ------------------------------------------------------------------------------ episodes
class EpisodeWindow:
    """Utilisation and packed items of the last ``size`` finished training episodes.

    Examples:
        >>> w = EpisodeWindow(size=2)
        >>> w.add(torch.tensor([0.5, 0.75, 1.0]), torch.tensor([3, 4, 5]))
        >>> w.metrics()["train/utilization"], w.count
        (0.875, 3)
    """

    def __init__(self, size: int = 100):
        self.size = int(size)
        self.utilization = torch.zeros(0, dtype=torch.float64)
        self.packed_items = torch.zeros(0, dtype=torch.float64)
        self.count = 0

    def add(self, utilization: Tensor, packed_items: Tensor) -> None:
        """Append finished episodes (1-d tensors of equal length)."""
        self.utilization = torch.cat([self.utilization, utilization.double().cpu()])[-self.size:]
        self.packed_items = torch.cat([self.packed_items, packed_items.double().cpu()])[-self.size:]
        self.count += len(utilization)

    def add_batch(self, batch: TensorDictBase, bin_volume: int) -> None:
        """Append the episodes that end inside a collected ``[N, T]`` batch."""
        nxt = batch.get("next")
        done = nxt.get("done").reshape(batch.shape)
        self.add(nxt.get("packed_volume")[done].double() / bin_volume, nxt.get("packed_items")[done])

    def metrics(self) -> dict[str, float]:
        """Window means (NaN-free: empty until the first episode ends) and the episode count."""
        out = {"train/episodes": float(self.count)}
        if len(self.utilization):
            out["train/utilization"] = float(self.utilization.mean())
            out["train/packed_items"] = float(self.packed_items.mean())
        return out

    def state_dict(self) -> dict[str, Any]:
        """Window contents and count."""
        return {"utilization": self.utilization.clone(), "packed_items": self.packed_items.clone(),
                "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        self.utilization = state["utilization"].clone()
        self.packed_items = state["packed_items"].clone()
        self.count = int(state["count"])


# ----------------------------------------------------------------------------- algorithm
#: the entries of a network file that describe how it was made (no weights)
RECORD_KEYS = ("algorithm", "frames", "updates", "config", "train_seconds", "iterations", "earlier",
               "command")


def network_record(path: str | os.PathLike) -> dict[str, Any]:
    """How the network file at ``path`` was made: its run's config, frames, updates, time
    and, when that run started from another network, that one's record as ``earlier``.

    Examples:
        >>> import tempfile, os
        >>> from rlpack.models import EnvShape, PackingNet, save_checkpoint
        >>> p = save_checkpoint(os.path.join(tempfile.mkdtemp(), "net.pt"),
        ...                     PackingNet(EnvShape((4, 4, 4)), "tiny"), frames=12, train_seconds=3.5)
        >>> network_record(p)
        {'frames': 12, 'train_seconds': 3.5}
    """
    data = load_checkpoint(path)
    return {k: data[k] for k in RECORD_KEYS if k in data}


class NetworkAlgorithm(Algorithm):
    """What every network-trained algorithm shares: held-out evaluation, export, frames.

    Subclasses set ``self.net`` (a :class:`~rlpack.models.PackingNet`), ``self.cfg``,
    ``self.eval_set``, ``self.frames_done`` and ``self.updates``.
    """

    def scored_network(self) -> PackingNet:
        """The network that :meth:`evaluate` scores and :meth:`export_network` writes."""
        return self.net

    def evaluate(self) -> dict[str, float]:
        """Greedy network policy (no search, non-oracle) on the held-out set."""
        return self._evaluate(self.scored_network())

    def _evaluate(self, net: PackingNet) -> dict[str, float]:
        result = evaluate(NetworkPolicy(net, mode="greedy"), self.eval_set,
                          bin_size=self.cfg.bin_size, buffer_size=self.cfg.buffer_size,
                          rotations=self.cfg.rotations, rules=self.cfg.rules,
                          lookahead=self.cfg.lookahead, device=self.cfg.device)
        summary = result.summary()
        return {"utilization": summary["mean"]["utilization"],
                "packed_items": summary["mean"]["packed_items"], "time_s": result.wall_time}

    #: the start network's own record (:func:`network_record`) when the run began from
    #: another network file (``init_network``); exported networks carry it as ``earlier``
    start_record: dict[str, Any] | None = None

    def export_network(self, path: pathlib.Path, **extra: Any) -> None:
        """Write the network (:func:`rlpack.models.save_checkpoint`; ``load_network`` reads it)
        with the ``extra`` entries, and the start network's record as ``earlier`` (so a
        network file keeps its whole lineage: each run's config, frames and time)."""
        if self.start_record is not None:
            extra.setdefault("earlier", self.start_record)
        save_checkpoint(path, self.scored_network(), algorithm=self.name, frames=self.frames_done,
                        updates=self.updates, config=_plain(dataclasses.asdict(self.cfg)), **extra)

    @property
    def frames(self) -> int:
        """Env steps collected so far."""
        return self.frames_done


class ActorCriticAlgorithm(NetworkAlgorithm):
    """Collector + actor-critic network + GAE; subclasses implement :meth:`update`.

    Construction seeds torch's global RNG with ``cfg.seed`` (network initialisation
    and the collector's action sampling use it; :func:`rlpack.training.train`
    saves and restores it with every checkpoint). ``cfg.threads`` is applied by the
    recipe (``recipes/train.py``), not here.

    Args:
        cfg: a :class:`ModelFreeConfig` (or subclass).
    """

    name = "actor-critic"

    def __init__(self, cfg: ModelFreeConfig):
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.env = make_env(cfg, num_envs=cfg.num_envs if cfg.collector == "local" else 1)
        self.net = make_network(self.env, cfg)
        self.actor, self.critic = make_actor_critic(self.net)
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=self.critic,
                             average_gae=False)
        self.collector = self._make_collector()
        self._batches = iter(self.collector)
        self.eval_set = make_eval_set(cfg)
        self.episodes = EpisodeWindow()
        self.frames_done = 0
        self.updates = 0
        self.bin_volume = math.prod(cfg.bin_size)
        self.optimizer = self.make_optimizer()

    # ------------------------------------------------------------- to implement
    @abc.abstractmethod
    def make_optimizer(self) -> torch.optim.Optimizer:
        """The optimizer over ``self.net`` (called at the end of ``__init__``)."""

    @abc.abstractmethod
    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Update the network from a ``[num_envs, rollout_steps]`` batch holding advantages."""

    def _make_collector(self):
        """``collector`` local: a ``Collector`` over ``self.env``; multi: a
        ``MultiSyncCollector``, ray: a :class:`~rlpack.distributed.RayCollection`, both
        over :func:`worker_env` rows and worker-built actors synced from ``self.actor``."""
        cfg = self.cfg
        frames = cfg.num_envs * cfg.rollout_steps
        if cfg.collector == "local":
            return Collector(self.env, self.actor, frames_per_batch=frames, total_frames=-1,
                             device=cfg.device, auto_register_policy_transforms=False)
        envs = [functools.partial(worker_env, cfg, w) for w in range(cfg.workers)]
        actors = [functools.partial(_worker_actor, cfg, w) for w in range(cfg.workers)]
        if cfg.collector == "multi":
            return MultiSyncCollector(envs, self.actor, policy_factory=actors, frames_per_batch=frames,
                                      total_frames=-1, device=cfg.device, cat_results=0)
        from rlpack.distributed import RayCollection

        return RayCollection(envs, actors, self.actor, frames, address=cfg.ray_address,
                             device=cfg.device, prefetch=cfg.prefetch)

    # ------------------------------------------------------------------ helpers
    def clip_gradients(self) -> float | None:
        """Clip the gradient norm to ``max_grad_norm``; the norm before, or None (no clip)."""
        if not self.cfg.max_grad_norm:
            return None
        return float(torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.max_grad_norm))

    # -------------------------------------------------------------- Algorithm
    def iteration(self, index: int) -> dict[str, float]:
        """Collect ``num_envs * rollout_steps`` frames, compute advantages, update once."""
        t0 = time.perf_counter()
        with torch.no_grad():  # the collector's policy calls would otherwise build graphs
            batch = next(self._batches)
        collect_s = time.perf_counter() - t0
        self.frames_done += batch.numel()
        self.episodes.add_batch(batch, self.bin_volume)
        with torch.no_grad():  # targets only: no gradients (and no K-FAC statistics) here
            self.advantage(batch)
        t1 = time.perf_counter()
        metrics = self.update(batch)
        self.updates += 1
        if self.cfg.collector != "local":  # the workers collect the next batch with these weights
            self.collector.update_policy_weights_()
        metrics.update(self.episodes.metrics())
        metrics["time/collect_s"] = collect_s
        metrics["time/update_s"] = time.perf_counter() - t1
        metrics["frames_per_s"] = batch.numel() / (time.perf_counter() - t0)
        metrics["train/return_target"] = float(batch.get("value_target").mean())
        return metrics

    def state_dict(self) -> dict[str, Any]:
        """Network, optimizer, counters, episode window, and the env stream and in-flight env
        rows (``local``) or each Ray worker's (``ray``; ``multi`` restarts its episodes)."""
        state = {"network": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                 "optimizer": self.optimizer.state_dict(),
                 "frames": self.frames_done, "updates": self.updates,
                 "episodes": self.episodes.state_dict()}
        if self.cfg.collector == "local":
            state["env"] = {"source_position": self.env.source.position,
                            "rng": self.env.rng.get_state()}
            state["rollout"] = self._env_rows().to_dict()
        elif self.cfg.collector == "ray":
            state["ray_workers"] = self.collector.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the config must describe the same env and network)."""
        local = self.cfg.collector == "local"
        if local:
            held = int(state["rollout"]["height_map"].shape[0])
            if held != self.env.batch_size[0]:
                raise ValueError(f"checkpoint holds {held} env rows, the config has "
                                 f"num_envs={self.cfg.num_envs}")
        self.net.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.frames_done, self.updates = int(state["frames"]), int(state["updates"])
        self.episodes.load_state_dict(state["episodes"])
        if local:
            self.env.source.position = int(state["env"]["source_position"])
            self.env.rng.set_state(state["env"]["rng"])
            rows = TensorDict(state["rollout"], batch_size=self.env.batch_size, device=self.env.device)
            self._carrier().update(rows)
            return
        if self.cfg.collector == "ray":
            self.collector.load_state_dict(state["ray_workers"])
        self.collector.update_policy_weights_()

    def close(self) -> None:
        """Stop the collector (and its worker processes or Ray actors)."""
        self.collector.shutdown()

    # -------------------------------------------------------------- internals
    def _carrier(self) -> TensorDictBase:
        """The collector's current env rows (TorchRL keeps them between batches)."""
        carrier = getattr(self.collector, "_carrier", None)
        if carrier is None:
            raise RuntimeError("this torchrl Collector keeps no `_carrier`; the rollout state "
                               "cannot be checkpointed (torchrl version changed?)")
        return carrier

    def _env_rows(self) -> TensorDictBase:
        keys = list(self.env.observation_spec.keys()) + ["done", "terminated"]
        return self._carrier().select(*keys).clone()


def _plain(value: Any) -> Any:
    """A config dict with tuples as lists (the network file loads with ``weights_only``)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value
