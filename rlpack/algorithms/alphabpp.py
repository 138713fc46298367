"""AlphaBPP: the seed paper's AlphaGo adaptation, trained with TorchRL parts end to end.

Puche & Lee 2022, sections "Neural Architecture", "Algorithm", "Data augmentation".
One :meth:`AlphaBPP.iteration` is:

1. **Data generation.** A TorchRL ``Collector`` (``collector="local"``; or a
   ``MultiSyncCollector`` with ``"multi"``, a ``RayCollector`` with ``"ray"``, of
   ``workers`` processes or Ray actors: :mod:`rlpack.distributed`) steps ``num_envs`` :class:`~rlpack.envs.PackingEnv` rows for
   ``steps_per_iteration`` steps with :class:`SearchPolicy` as its policy: the
   :class:`~rlpack.planners.MCTS` with the current network as prior and as rollout
   policy (actions sampled from it), ``simulations`` simulations per decision,
   ``oracle`` search-time knowledge of the item sequence (the paper trains with it).
   At each episode's first decision the greedy network (argmax) plays the whole
   sequence once: its return is the episode's *baseline* (``episode_baseline``,
   carried through the episode by the collector), the search scores simulations
   against it (``search_baseline="episode"``, the paper) or against a greedy
   rollout from the current state (``"step"``, the planner's own default).
2. **Targets.** :class:`EpisodeAssembler` keeps every step until its episode ends
   (steps are matched across batches by the collector's trajectory id), then labels
   each step with ``z = clamp(z_scale * (R - R_baseline) / 10, -1, 1)``: the episode
   return minus the baseline return, gamma = 1, in [-1, 1] (returns are at most 10).
   ``keep_episodes`` drops episodes that do not beat the baseline (``"better"``) or
   that are worse (``"not_worse"``, default), or keeps ``"all"``.
3. **Replay.** Each kept step ``(height_map, buffer[, lookahead], action_mask,
   mcts_policy, z)`` goes into a ``TensorDictPrioritizedReplayBuffer`` over a
   ``LazyTensorStorage``; with ``augment`` its 8 images under the bin's symmetries
   are stored instead (:class:`~rlpack.transforms.SymmetryExpand`, a write-time
   transform; 4 for a rectangular bin). **Priority** of a sample: its reducible loss
   ``(v - z)^2 + KL(pi || p)`` from its last update (new samples: the running
   maximum, as in Schaul et al. 2016), with exponents ``priority_alpha`` /
   ``priority_beta`` and importance weights in the loss.
4. **Update.** ``updates_per_iteration`` Adam steps (``lr``, 1e-3 in the paper) on
   batches of ``batch_size``, loss :class:`~rlpack.objectives.AlphaBPPLoss` (Eq. 2:
   ``(v - z)^2 - pi . log p + L2``); the learning rate is multiplied by ``lr_gamma``
   every ``lr_step`` updates (the paper: "decreased as the training progresses").

Before the first iteration two optional stages of AlphaGo's pipeline (Silver et al.
2016; not in the seed paper, off by default) prepare the policy network: the
supervised fit to a heuristic's moves (``pretrain_*``, :mod:`.imitation`), then
``rl_iterations`` self-critical policy-gradient iterations against the greedy network's
return on the same sequences (``rl_*``, :mod:`.self_critical`); each RL update is one
iteration of the run (so checkpoints, logs and held-out evaluations cover it), and the
search iterations follow.

Networks: one :class:`~rlpack.models.PackingNet` holding the paper's two independent
conv stacks (``net_width`` x ``net_depth``; paper 128 x 6), tanh value.

Checkpoint state (:meth:`state_dict`): network, optimizer, schedule, the replay
buffer (``state_dict()``: storage, priority trees, writer, its sampling generator),
the unfinished episodes' steps, the collector's in-flight env rows and trajectory
counter, the env's sequence stream, the planner's random stream and the counters;
:func:`rlpack.training.train` adds the global RNG states. A resumed single-process
run continues exactly (the tests check bit-equality), and so does a ``"ray"`` run
(each worker's stream position, in-flight rows and random states are checkpointed);
with ``"multi"`` the workers' in-flight episodes are restarted instead.

Examples:
    >>> cfg = AlphaBPPConfig(bin_size=(4, 4, 4), size_range=(1, 2), num_envs=2, net_width=8,
    ...                      net_depth=2, simulations=4, eval_num=2, min_replay=1,
    ...                      batch_size=8, updates_per_iteration=1, steps_per_iteration=4)
    >>> algo = AlphaBPP(cfg)
    >>> metrics = algo.iteration(0)
    >>> algo.frames, len(algo.replay) % 8
    (8, 0)
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from rlpack.algorithms.common import NetworkAlgorithm, network_record
from rlpack.data import GENERATORS, make_sequences, resolve_size_range
from rlpack.envs import PackingEnv
from rlpack.models import (PRECISIONS, EnvShape, NetConfig, NetworkPolicy, PackingNet, load_network,
                           observation_keys, resolve_precision)
from rlpack.objectives import AlphaBPPLoss
from rlpack.planners import MCTS, ItemModel, SequenceTails
from rlpack.policies import HEURISTICS, make_policy
from rlpack.training import CommonConfig
from rlpack.training.config import collector_problems
from rlpack.transforms import SymmetryExpand

from .common import env_settings, make_env, make_eval_set, worker_env
from .episodes import EpisodeAssembler, _RecentEpisodes
from .imitation import fit_policy, teacher_steps
from .search_policy import NetworkModule, SearchPolicy
from .self_critical import BASELINES, paired_episodes, self_critical_loss

__all__ = ["AlphaBPP", "AlphaBPPConfig", "EpisodeAssembler", "NetworkModule", "SearchPolicy"]

KEEP_CHOICES = ("all", "not_worse", "better")
ITEM_MODELS = ("uniform", "training", "tails")
POLICY_TARGETS = ("visits", "action")
RL_SEED_OFFSET = 7919  # the RL stage's sequences and sampling: seed + this (training streams only;
#                        with workers >= 2, worker 1's env stream starts from the same seed)
DTYPES = {"float32": None, "bfloat16": torch.bfloat16, "float16": torch.float16}


@dataclass
class AlphaBPPConfig(CommonConfig):
    """AlphaBPP: MCTS data generation, prioritized augmented replay, Eq. 2 loss, Adam."""

    # env extras (same names as the model-free configs: rlpack.algorithms.common reads them)
    # item sides of the generators (training and eval); None: scaled to the bin, resolved
    # here (rlpack.data.resolve_size_range: 2..5 at 10, 4..10 at 20, 6..16 at 32)
    size_range: tuple[int, int] | None = None
    sequence_length: int = 100  # items per RS sequence
    eval_seed: int = 1_000_003  # generator seed of the held-out set (never the training seed)
    threads: int = 1  # torch intra-op threads; 0 = torch's default (1 is fastest on a busy CPU)
    precision: str = "auto"  # the nets' forward passes: auto (bfloat16 autocast + channels-last
    #                          where the device is fast at it, else float32) | float32 | bfloat16
    flush_denormal: bool = True  # CPU: treat subnormal floats as 0 (see AlphaBPP)
    # data generation: the search
    simulations: int = 100  # per decision (paper: 100)
    oracle: bool = True  # the search knows the sequence (paper: on for training)
    search_baseline: str = "episode"  # episode (paper) | step (greedy from the current state;
    #                                   with oracle off it keeps the planner's paired baselines)
    leaf_eval: str = "rollout"  # rollout (paper) | value (the paper's ablation)
    rollout_temperature: float = 1.0  # rollouts sample softmax(logits / T); 0 = greedy rollouts
    item_model: str = "uniform"  # non-oracle search's unseen items: uniform over size_range,
    #                              "training" (the frequencies of 1000 training sequences) or
    #                              "tails" (those sequences continued from the volume seen)
    c_puct: float = 0.3
    temperature: float = 0.0  # 0 = play the most visited action; > 0 samples visits^(1/T)
    dirichlet_alpha: float = 0.0  # root noise (0 = none)
    dirichlet_fraction: float = 0.25
    root_selection: str = "puct"  # puct (paper) | halving: sequential halving at the root
    considered_actions: int = 4  # halving: root actions of highest prior it compares
    q_scale: float = 100.0  # halving: scores log p + q_scale * Q
    policy_target: str = "visits"  # visits (paper: the root visit distribution) | action:
    #                                one-hot on the search's move (a sharper target)
    search_dtype: str = "float32"  # network precision inside the search: float32 | bfloat16
    steps_per_iteration: int = 1  # env steps per env row per iteration
    play: str = "search"  # search (paper): act with the search's move | network: act with the
    #                       greedy network and learn the search's policy at the states the
    #                       network itself reaches (DAgger, Ross et al. 2011)
    # targets
    keep_episodes: str = "not_worse"  # all | not_worse | better (than the baseline)
    z_scale: float = 1.0  # z = clamp(z_scale * (R - R_baseline) / 10, -1, 1)
    # replay
    replay_size: int = 200_000  # stored samples (after augmentation)
    augment: bool = True  # store the 8 symmetric images of every sample
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    min_replay: int = 1024  # stored samples before the first update
    # optimisation (Adam at lr; CommonConfig.lr = 1e-3, the paper's)
    batch_size: int = 256
    updates_per_iteration: int = 4
    l2_policy: float = 1e-4
    l2_value: float = 1e-4
    lr_step: int = 1000  # optimizer updates between learning-rate decreases
    lr_gamma: float = 0.5  # factor of each decrease
    max_grad_norm: float = 0.0  # gradient-norm clip; 0 = none
    # supervised warm start (AlphaGo's SL stage; not in the seed paper): "" = off, else a
    # heuristic's name (e.g. "best") whose moves the policy net fits before the first iteration
    pretrain_teacher: str = ""
    pretrain_episodes: int = 16000  # teacher episodes on training sequences (own seed)
    pretrain_epochs: int = 3
    pretrain_lr_decay: float = 1.0  # the warm start's learning rate (lr) x this after each epoch
    pretrain_play: str = "teacher"  # teacher | network: the network (greedy, e.g. an
    #                                 init_network) plays and the teacher labels the states it
    #                                 reaches (DAgger, Ross et al. 2011)
    # AlphaGo's RL stage (not in the seed paper): after the warm start, before any search,
    # rl_iterations policy-gradient updates against the greedy network's return on the same
    # sequences (see rlpack.algorithms.self_critical); each is one iteration of the run
    rl_iterations: int = 0
    rl_sequences: int = 32  # training sequences per update, each played greedily once and
    rl_samples: int = 4  # ... this many times sampling the policy
    rl_lr: float = 2e-5  # Adam, policy parameters only
    # the RL stage's step is rl_lr * rl_lr_gamma ** (updates done // rl_lr_step): a function
    # of the update count, so a resumed run (or one whose config changes it) keeps the schedule
    rl_lr_step: int = 1000
    rl_lr_gamma: float = 1.0  # 1 = a constant step
    # what a sampled return is scored against: "greedy" (the sequence's greedy return, the
    # seed paper's baseline) or "samples" (the mean of its other samples; rl_samples >= 2)
    rl_baseline: str = "greedy"
    # > 0: also keep an exponential moving average of the weights over the RL updates (this
    # decay an update; 0.99 spans about the last 100). While the stage runs, the held-out
    # evaluation scores it (and the live weights, as eval/live_*) and network files hold it;
    # when the stage ends the network takes its weights. It never changes an update.
    rl_average: float = 0.0
    # the nets also read the action mask as b*(k+1) input planes (NetConfig.mask_planes)
    net_mask_planes: bool = False
    # ... and the ranking of every action by a heuristic ("best"; "" = none) as b*(k+1)
    # more planes (NetConfig.score_planes); an init_network without them gains them at
    # zero weight (PackingNet.with_score_planes: it starts acting as it did)
    net_score_planes: str = ""
    # ... added to the logits times this weight too (NetConfig.score_prior; 0: planes only)
    net_score_prior: float = 0.0
    # a network.pt whose weights start the run (an earlier run's; of any bin size; a narrower
    # one widens to net_width)
    init_network: str = ""

    def __post_init__(self) -> None:
        self.size_range = resolve_size_range(self.size_range, self.bin_size)
        checks = [  # (field, requirement, ok)
            ("simulations", ">= 1", self.simulations >= 1),
            ("num_envs", ">= 1", self.num_envs >= 1),
            ("steps_per_iteration", ">= 1", self.steps_per_iteration >= 1),
            ("search_baseline", "in ('episode', 'step')", self.search_baseline in ("episode", "step")),
            ("play", "in ('search', 'network')", self.play in ("search", "network")),
            ("leaf_eval", "in ('rollout', 'value')", self.leaf_eval in ("rollout", "value")),
            ("rollout_temperature", ">= 0", self.rollout_temperature >= 0),
            ("item_model", f"in {ITEM_MODELS}", self.item_model in ITEM_MODELS),
            ("root_selection", "in ('puct', 'halving')", self.root_selection in ("puct", "halving")),
            ("considered_actions", ">= 1", self.considered_actions >= 1),
            ("q_scale", ">= 0", self.q_scale >= 0),
            ("policy_target", f"in {POLICY_TARGETS}", self.policy_target in POLICY_TARGETS),
            ("search_dtype", f"in {tuple(DTYPES)}", self.search_dtype in DTYPES),
            ("precision", f"in {PRECISIONS}", self.precision in PRECISIONS),
            ("keep_episodes", f"in {KEEP_CHOICES}", self.keep_episodes in KEEP_CHOICES),
            ("z_scale", "> 0", self.z_scale > 0),
            ("replay_size", ">= batch_size", self.replay_size >= self.batch_size),
            ("batch_size", ">= 1", self.batch_size >= 1),
            ("updates_per_iteration", ">= 0", self.updates_per_iteration >= 0),
            ("min_replay", ">= 1", self.min_replay >= 1),
            ("priority_alpha", ">= 0", self.priority_alpha >= 0),
            ("priority_beta", ">= 0", self.priority_beta >= 0),
            ("l2_policy", ">= 0", self.l2_policy >= 0),
            ("l2_value", ">= 0", self.l2_value >= 0),
            ("lr_step", ">= 1", self.lr_step >= 1),
            ("lr_gamma", "in (0, 1]", 0 < self.lr_gamma <= 1),
            ("max_grad_norm", ">= 0", self.max_grad_norm >= 0),
            ("threads", ">= 0", self.threads >= 0),
            ("eval_num", ">= 1", self.eval_num >= 1),
            ("pretrain_episodes", ">= 1", self.pretrain_episodes >= 1),
            ("pretrain_epochs", ">= 1", self.pretrain_epochs >= 1),
            ("pretrain_lr_decay", "in (0, 1]", 0 < self.pretrain_lr_decay <= 1),
            ("pretrain_play", "'teacher' or 'network'", self.pretrain_play in ("teacher", "network")),
            ("rl_iterations", ">= 0", self.rl_iterations >= 0),
            ("rl_sequences", ">= 1", self.rl_sequences >= 1),
            ("rl_samples", ">= 1", self.rl_samples >= 1),
            ("rl_lr", "> 0", self.rl_lr > 0),
            ("rl_lr_step", ">= 1", self.rl_lr_step >= 1),
            ("rl_lr_gamma", "in (0, 1]", 0 < self.rl_lr_gamma <= 1),
            ("rl_baseline", f"in {BASELINES} ('samples': rl_samples >= 2)",
             self.rl_baseline == "greedy" or (self.rl_baseline in BASELINES and self.rl_samples >= 2)),
            ("rl_average", "in [0, 1)", 0 <= self.rl_average < 1),
        ]
        bad = [f"{name} {need} (got {getattr(self, name)!r})" for name, need, ok in checks if not ok]
        if self.pretrain_teacher and self.pretrain_teacher not in HEURISTICS:
            bad.append(f"pretrain_teacher a heuristic {sorted(HEURISTICS)} or '' "
                       f"(got {self.pretrain_teacher!r})")
        bad += collector_problems(self)
        if bad:
            raise ValueError(f"{type(self).__name__}: need " + "; ".join(bad))
        if self.eval_data == self.data and self.eval_seed == self.seed:
            raise ValueError(f"eval_seed ({self.eval_seed}) equals the training seed: the held-out "
                             f"{self.data!r} sequences would be training sequences")


# --------------------------------------------------------------------------- algorithm
def make_network(env: PackingEnv, cfg: AlphaBPPConfig) -> PackingNet:
    """The paper's two networks (independent trunks, tanh value) of ``net_width`` x ``net_depth``.

    Examples:
        >>> cfg = AlphaBPPConfig(bin_size=(4, 4, 4), size_range=(1, 2), net_width=8, net_depth=2)
        >>> net = make_network(make_env(cfg, num_envs=1), cfg)
        >>> net.config.width, net.config.depth, net.config.shared_trunk, net.config.value_tanh
        (8, 2, False, True)
    """
    config = NetConfig(width=cfg.net_width, depth=cfg.net_depth, shared_trunk=False, value_tanh=True,
                       mask_planes=cfg.net_mask_planes, score_planes=cfg.net_score_planes,
                       score_rules=cfg.rules, score_prior=cfg.net_score_prior)
    net = PackingNet(EnvShape.from_env(env), config).to(cfg.device)
    return net.set_precision(resolve_precision(cfg.precision, cfg.device))


def make_item_model(env: PackingEnv, cfg: AlphaBPPConfig) -> ItemModel | None:
    """The non-oracle search's model of unseen items: ``None`` (the planner's uniform
    default) or, with ``item_model="training"``, the item frequencies of the env's first
    1000 training sequences (``"tails"``: those sequences continued from the volume seen,
    :class:`~rlpack.planners.SequenceTails`)."""
    if cfg.item_model == "uniform" or cfg.oracle:
        return None
    sequences = env.source.get(torch.arange(1000))
    if cfg.item_model == "tails":
        return SequenceTails(sequences, name=f"{cfg.data} training sequences")
    return ItemModel.empirical(sequences, name=f"{cfg.data} training frequencies")


def make_search_policy(env: PackingEnv, net: PackingNet, cfg: AlphaBPPConfig,
                       seed: int | None = None) -> SearchPolicy:
    """:class:`SearchPolicy` over an :class:`~rlpack.planners.MCTS` with ``net`` as prior and rollouts."""
    dtype = DTYPES[cfg.search_dtype]
    prior = NetworkModule(net, "policy", dtype)
    value = NetworkModule(net, "value", dtype) if cfg.leaf_eval == "value" else None
    mcts = MCTS(env, simulations=cfg.simulations, rollout_policy="prior", prior_net=prior,
                rollout_temperature=cfg.rollout_temperature, item_model=make_item_model(env, cfg),
                value_net=value, leaf_eval=cfg.leaf_eval, oracle=cfg.oracle, c_puct=cfg.c_puct,
                temperature=cfg.temperature, dirichlet_alpha=cfg.dirichlet_alpha,
                dirichlet_fraction=cfg.dirichlet_fraction, size_range=cfg.size_range,
                root_selection=cfg.root_selection, considered_actions=cfg.considered_actions,
                q_scale=cfg.q_scale, backend="torch", seed=cfg.seed if seed is None else seed)
    return SearchPolicy(mcts, cfg.search_baseline, cfg.play, cfg.policy_target)


def _worker_env(cfg: AlphaBPPConfig, worker: int) -> PackingEnv:
    """Worker ``worker``'s env: its share of the rows, its own generator seed."""
    return make_env(cfg, num_envs=cfg.num_envs // cfg.workers, seed=cfg.seed + 7919 * worker)


def _worker_policy(cfg: AlphaBPPConfig, worker: int) -> SearchPolicy:
    """Worker ``worker``'s search policy, built in the worker (the planner's random
    generator cannot be pickled); the collector then syncs its network weights."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.flush_denormal:
        torch.set_flush_denormal(True)
    env = make_env(cfg, num_envs=1)
    return make_search_policy(env, make_network(env, cfg), cfg, seed=cfg.seed + 7919 * worker)


class AlphaBPP(NetworkAlgorithm):
    """The AlphaGo adaptation (see the module docstring for one iteration).

    Construction seeds torch's global RNG with ``cfg.seed`` (network initialisation),
    sets ``cfg.threads`` and, with ``flush_denormal``, ``torch.set_flush_denormal(True)``:
    the L2 term drives unused weights (and Adam's moments) into the subnormal range,
    where x86 float arithmetic is many times slower (measured here: updates 10x slower
    after ~250 iterations of the CPU config; the bfloat16 search is not affected).

    Args:
        cfg: an :class:`AlphaBPPConfig`.
    """

    name = "alphabpp"

    def __init__(self, cfg: AlphaBPPConfig):
        self.cfg = cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        if cfg.flush_denormal:
            torch.set_flush_denormal(True)
        torch.manual_seed(cfg.seed)
        self.env = make_env(cfg, num_envs=cfg.num_envs if cfg.collector == "local" else 1)
        self.net = make_network(self.env, cfg)
        if cfg.init_network:
            self._load_init_network(cfg.init_network)
        self.policy = make_search_policy(self.env, self.net, cfg)
        self.bin_volume = math.prod(cfg.bin_size)
        self.obs_keys = observation_keys(self.net)
        self.assembler = EpisodeAssembler(list(dict.fromkeys(self.obs_keys + ["action_mask"]))
                                          + ["mcts_policy"],
                                          self.bin_volume, cfg.z_scale)
        self.replay = self._make_replay()
        self.loss = AlphaBPPLoss.from_network(self.net, l2_policy=cfg.l2_policy, l2_value=cfg.l2_value)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, cfg.lr_step, cfg.lr_gamma)
        self.collector = self._make_collector()
        self._batches = iter(self.collector)
        self.eval_set = make_eval_set(cfg)
        self.episodes = _RecentEpisodes()
        self.frames_done = 0
        self.updates = 0
        self.samples_written = 0
        self.pretrained = not cfg.pretrain_teacher
        self._checkpoint_due = False
        self.rl_done = 0
        self.rl_optimizer = torch.optim.Adam(self.net.policy_parameters(), lr=cfg.rl_lr)
        self.rl_generator = torch.Generator(device=cfg.device).manual_seed(cfg.seed + RL_SEED_OFFSET)
        self.rl_average = self._make_average()

    # ------------------------------------------------------------------ building
    def _make_average(self) -> AveragedModel | None:
        """The RL stage's moving average of the weights (a copy of the network now), or None."""
        if not self.cfg.rl_average or self.rl_done >= self.cfg.rl_iterations:
            return None
        return AveragedModel(self.net, multi_avg_fn=get_ema_multi_avg_fn(self.cfg.rl_average))

    def _load_init_network(self, path: str) -> None:
        """Start from the weights in ``path``; a network of another bin size moves to this
        one (:meth:`PackingNet.at_bin_size`). A linear value head cannot move, and a
        policy-only file has no value: this network's freshly initialised value weights
        are kept then (the policy moves). A start without this config's score planes
        gains them at zero weight (:meth:`PackingNet.with_score_planes`), and a start
        narrower than this config's width grows to it (:meth:`PackingNet.widened`: the
        same function, the new planes read at zero weight)."""
        start = load_network(path, self.cfg.device)
        self.start_record = network_record(path)
        if start.shape.bin_size != self.net.shape.bin_size:
            start = start.at_bin_size(self.net.shape.bin_size)
        if self.net.config.score_planes and not start.config.score_planes:
            start = start.with_score_planes(self.net.config.score_planes,
                                            self.net.config.score_rules,
                                            self.net.config.score_prior)
        if start.config.width < self.net.config.width:
            start = start.widened(self.net.config.width)
        if start.config != self.net.config or start.shape != self.net.shape:
            raise ValueError(f"init_network {path!r}: its network ({start.config}, "
                             f"{start.shape}) does not match this config's "
                             f"({self.net.config}, {self.net.shape})")
        # a start without a value (its head bound to another bin, or a policy-only file)
        # keeps this network's fresh value weights
        self.net.load_state_dict({**self.net.state_dict(), **start.state_dict()})

    def _make_replay(self) -> TensorDictPrioritizedReplayBuffer:
        cfg = self.cfg
        replay = TensorDictPrioritizedReplayBuffer(
            alpha=cfg.priority_alpha, beta=cfg.priority_beta, priority_key="td_error",
            storage=LazyTensorStorage(cfg.replay_size, device=cfg.device),
            batch_size=cfg.batch_size, generator=torch.Generator().manual_seed(cfg.seed))
        if cfg.augment:
            replay.append_transform(SymmetryExpand(cfg.bin_size, cfg.rotations))
        return replay

    def _make_collector(self):
        cfg = self.cfg
        frames = cfg.num_envs * cfg.steps_per_iteration
        if cfg.collector == "local":
            return Collector(self.env, self.policy, frames_per_batch=frames, total_frames=-1,
                             device=cfg.device, auto_register_policy_transforms=False)
        factories = [functools.partial(_worker_policy, cfg, w) for w in range(cfg.workers)]
        if cfg.collector == "ray":  # worker 0 plays the local run's stream, the others their own
            from rlpack.distributed import RayCollection

            envs = [functools.partial(worker_env, cfg, w) for w in range(cfg.workers)]
            return RayCollection(envs, factories, self.policy, frames, address=cfg.ray_address,
                                 device=cfg.device, prefetch=cfg.prefetch)
        envs = [functools.partial(_worker_env, cfg, w) for w in range(cfg.workers)]
        # ``policy`` is only read for its weights; each worker builds its own from the factory
        return MultiSyncCollector(envs, self.policy, policy_factory=factories, frames_per_batch=frames,
                                  total_frames=-1, device=cfg.device, cat_results=0)

    # ------------------------------------------------------------------ one iteration
    def _store(self, steps: TensorDictBase, episodes: TensorDictBase) -> int:
        """Filter finished episodes' steps by ``keep_episodes`` and write them to the replay."""
        keep = {"all": lambda a: torch.ones_like(a, dtype=torch.bool),
                "not_worse": lambda a: a >= -1e-6,
                "better": lambda a: a > 1e-6}[self.cfg.keep_episodes]
        advantage = episodes.get("return") - episodes.get("baseline")
        self.episodes.add(utilization=episodes.get("return") / 10.0,
                          baseline_utilization=episodes.get("baseline") / 10.0,
                          packed_items=episodes.get("packed_items"),
                          beat=(advantage > 1e-6).double(), kept=keep(advantage).double())
        steps = steps[keep(steps.get("advantage"))]
        count = steps.shape[0]  # (TensorDict.numel() is 1 for an empty batch)
        if not count:
            return 0
        data = steps.select(*self.obs_keys, "action_mask", "mcts_policy", "z")
        data.set("height_map", data.get("height_map").to(torch.int16))
        self.replay.extend(data.to(self.cfg.device))
        self.samples_written += count
        return count

    def _update(self) -> dict[str, float]:
        batch = self.replay.sample()
        losses = self.loss(batch)
        total = losses.get("loss_value") + losses.get("loss_policy") + losses.get("loss_l2")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.cfg.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.max_grad_norm)
        self.optimizer.step()
        self.scheduler.step()
        self.replay.update_tensordict_priority(batch)
        self.updates += 1
        out = {k: float(v.detach()) for k, v in losses.items()}
        out["loss"] = float(total.detach())
        return out

    def pretrain(self) -> dict[str, float]:
        """The supervised warm start (``pretrain_teacher``), once per run (see :mod:`.imitation`).

        The teacher plays ``pretrain_episodes`` training episodes on its own generator
        stream (seed ``cfg.seed + 104729``: neither the search's nor the held-out set's);
        with ``pretrain_play="network"`` the network plays them greedily and the teacher
        labels the states it reaches (DAgger).
        """
        cfg = self.cfg
        env = make_env(cfg, num_envs=256, seed=cfg.seed + 104729)
        actor = NetworkPolicy(self.net) if cfg.pretrain_play == "network" else None
        data = teacher_steps(env, make_policy(cfg.pretrain_teacher, env), cfg.pretrain_episodes,
                             self.obs_keys, actor=actor)
        data.set("height_map", data.get("height_map").to(torch.int16))
        metrics = fit_policy(self.net, data, cfg.pretrain_epochs, cfg.batch_size, cfg.lr,
                             generator=torch.Generator().manual_seed(cfg.seed),
                             lr_decay=cfg.pretrain_lr_decay)
        if cfg.collector != "local":
            self.collector.update_policy_weights_()
        self.pretrained = self._checkpoint_due = True
        self.rl_average = self._make_average()  # from the fitted weights
        return metrics

    def rl_iteration(self) -> dict[str, float]:
        """One self-critical policy-gradient update (:mod:`.self_critical`), no search.

        Its sequences are training sequences ``rl_done * rl_sequences ...`` of the
        generator at seed ``seed + RL_SEED_OFFSET`` (or of the training file, cyclically).
        """
        cfg = self.cfg
        t0 = time.perf_counter()
        batch, metrics = paired_episodes(self.net, self._rl_sequences(), cfg.rl_samples,
                                         env_settings(cfg), self.rl_generator,
                                         baseline=cfg.rl_baseline)
        loss = self_critical_loss(self.net, batch, cfg.rl_sequences * cfg.rl_samples)
        self.rl_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        for group in self.rl_optimizer.param_groups:
            group["lr"] = self.rl_lr()
        self.rl_optimizer.step()
        self.rl_done += 1
        if self.rl_average is not None:
            self.rl_average.update_parameters(self.net)
            if self.rl_done == cfg.rl_iterations:  # the stage's result is its average
                self.net.load_state_dict(self.rl_average.module.state_dict())
                self.rl_average = None
        self.frames_done += int(metrics["rl/steps"])
        if self.rl_done == cfg.rl_iterations and cfg.collector != "local":
            self.collector.update_policy_weights_()
        metrics.update({"rl/loss": float(loss.detach()), "rl/iterations": float(self.rl_done),
                        "rl/lr": self.rl_optimizer.param_groups[0]["lr"],
                        "time/rl_s": time.perf_counter() - t0})
        return metrics

    def rl_lr(self) -> float:
        """The RL stage's Adam step for its next update (``rl_lr``, decayed by ``rl_lr_gamma``
        every ``rl_lr_step`` updates done)."""
        cfg = self.cfg
        return cfg.rl_lr * cfg.rl_lr_gamma ** (self.rl_done // cfg.rl_lr_step)

    def _rl_sequences(self) -> list[Tensor]:
        cfg, n = self.cfg, self.cfg.rl_sequences
        first = self.rl_done * n
        if cfg.data in GENERATORS:
            return make_sequences(cfg.data, n, first=first, seed=cfg.seed + RL_SEED_OFFSET,
                                  bin_size=cfg.bin_size, size_range=cfg.size_range,
                                  length=cfg.sequence_length)
        pool = self.env.source.data  # [S, T, 3], zero rows pad
        return [pool[(first + i) % len(pool)] for i in range(n)]

    def iteration(self, index: int) -> dict[str, float]:
        """Collect ``num_envs * steps_per_iteration`` searched steps, store, update
        (the first call runs :meth:`pretrain` first, when configured; the first
        ``rl_iterations`` calls are :meth:`rl_iteration` instead)."""
        warm_start = {} if self.pretrained else self.pretrain()
        if self.rl_done < self.cfg.rl_iterations:
            return {**warm_start, **self.rl_iteration()}
        t0 = time.perf_counter()
        batch = next(self._batches)
        collect_s = time.perf_counter() - t0
        self.frames_done += batch.batch_size.numel()
        steps, episodes = self.assembler.add(batch)
        stored = self._store(steps, episodes)
        t1 = time.perf_counter()
        metrics: dict[str, float] = {}
        if len(self.replay) >= self.cfg.min_replay and self.cfg.updates_per_iteration:
            runs = [self._update() for _ in range(self.cfg.updates_per_iteration)]
            metrics = {k: sum(r[k] for r in runs) / len(runs) for k in runs[0]}
            if self.cfg.collector != "local":
                self.collector.update_policy_weights_()
        metrics.update(self.episodes.metrics())
        metrics.update({
            "simulations_per_s": batch.batch_size.numel() * self.cfg.simulations / max(collect_s, 1e-9),
            "replay_size": float(len(self.replay)),
            "samples_stored": float(stored),
            "lr": float(self.optimizer.param_groups[0]["lr"]),
            "time/collect_s": collect_s,
            "time/update_s": time.perf_counter() - t1,
        })
        metrics.update(warm_start)
        return metrics

    # ------------------------------------------------------------------ Algorithm API
    def scored_network(self) -> PackingNet:
        """The RL stage's moving average while it runs (``rl_average``), else the network."""
        return self.net if self.rl_average is None else self.rl_average.module

    def evaluate(self) -> dict[str, float]:
        """:meth:`scored_network` on the held-out set, and the live weights beside an average."""
        scores = self._evaluate(self.scored_network())
        if self.rl_average is not None:
            scores.update({f"live_{k}": v for k, v in self._evaluate(self.net).items()})
        return scores

    def checkpoint_due(self) -> bool:
        """True once, right after the warm start: a crash then never redoes it."""
        due, self._checkpoint_due = self._checkpoint_due, False
        return due

    def state_dict(self) -> dict[str, Any]:
        """Network, optimizer, schedule, replay, pending steps, collector rows, streams, counters.

        The network's tensors are copies; the rest (optimizer moments, replay storage, the
        average) are the live tensors, as torch's own ``state_dict`` gives them: save the
        result (the training loop does) or ``copy.deepcopy`` it before training on.
        """
        state = {
            "network": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "replay": self.replay.state_dict(),
            "assembler": self.assembler.state_dict(),
            "episodes": self.episodes.state_dict(),
            "search_rng": self.policy.mcts.generator.get_state(),
            "counters": {"frames": self.frames_done, "updates": self.updates,
                         "samples_written": self.samples_written},
            "pretrained": self.pretrained,
            "rl": {"done": self.rl_done, "optimizer": self.rl_optimizer.state_dict(),
                   "generator": self.rl_generator.get_state(),
                   "average": None if self.rl_average is None else self.rl_average.state_dict()},
            "workers": self.cfg.workers,
        }
        if self.cfg.collector == "ray":
            state["ray_workers"] = self.collector.state_dict()
        if self.cfg.collector == "local":
            state["env"] = {"source_position": self.env.source.position,
                            "rng": self.env.rng.get_state()}
            state["carrier"] = self._carrier().exclude("next").clone().to_dict()
            state["traj_pool"] = self.collector._traj_pool.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the config must describe the same env and network)."""
        self.net.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.replay.load_state_dict(state["replay"])
        self.episodes.load_state_dict(state["episodes"])
        self.policy.mcts.generator.set_state(state["search_rng"])
        counters = state["counters"]
        self.frames_done, self.updates = int(counters["frames"]), int(counters["updates"])
        self.samples_written = int(counters["samples_written"])
        self.pretrained = bool(state.get("pretrained", True))
        if "rl" in state:
            self.rl_done = int(state["rl"]["done"])
            self.rl_optimizer.load_state_dict(state["rl"]["optimizer"])
            self.rl_generator.set_state(state["rl"]["generator"])
        # an average the checkpoint lacks (the run had it off) starts from the loaded weights
        self.rl_average = self._make_average()
        average = state.get("rl", {}).get("average")
        if self.rl_average is not None and average is not None:
            self.rl_average.load_state_dict(average)
        if self.cfg.collector == "ray":  # the workers continue their episodes: keep their steps
            self.assembler.load_state_dict(state["assembler"])
            self.collector.load_state_dict(state["ray_workers"])
        if self.cfg.collector == "local" and state.get("workers", 1) == 1:
            self.assembler.load_state_dict(state["assembler"])
            self.env.source.position = int(state["env"]["source_position"])
            self.env.rng.set_state(state["env"]["rng"])
            rows = TensorDict(state["carrier"], batch_size=self.env.batch_size)
            self._carrier().update(rows)
            self.collector._traj_pool.load_state_dict(state["traj_pool"])
        # with "multi", in-flight episodes are restarted: their pending steps never finish
        if self.cfg.collector != "local":
            self.collector.update_policy_weights_()

    def close(self) -> None:
        """Stop the collector (and its worker processes)."""
        self.collector.shutdown()

    # ------------------------------------------------------------------ internals
    def _carrier(self) -> TensorDictBase:
        carrier = getattr(self.collector, "_carrier", None)
        if carrier is None:
            raise RuntimeError("this torchrl Collector keeps no `_carrier`; the rollout state "
                               "cannot be checkpointed (torchrl version changed?)")
        return carrier
