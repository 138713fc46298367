"""The policy/value CNN: conv trunk(s), a fully convolutional policy head and a value head.

After the seed paper (Puche & Lee 2022, "Neural Architecture"): both the policy and
the value network are stacks of 3x3 conv layers (paper: 6 layers, 128 planes, ReLU)
over the input planes of :mod:`rlpack.models.features`. The policy head is a 1x1
conv to ``b*(k+1)`` channels, flattened channel-major, which is exactly the env's
flat action layout ``((slot*(k+1) + o)*W + x)*L + y``; masking by ``action_mask``
happens outside the network (see :mod:`rlpack.models.modules`). The value head
flattens its trunk's output into a linear layer to one number, squashed by tanh to
[-1, 1] (the paper's z) unless ``value_tanh=False`` (unbounded returns, PPO/A2C).

Bin sizes: the trunks and the policy head are convolutions, so their weights act on
any ``W x L``; :meth:`PackingNet.at_bin_size` (``load_network(path, bin_size=...)``)
moves a network to another bin. The default value head (``value_head="linear"``, a
layer over ``width*W*L`` features) is bound to its training bin: a moved network
keeps its policy and refuses :meth:`~PackingNet.state_value` by name
(:class:`ValueHeadBoundError`). ``value_head="pooled"`` averages the trunk's
features over the cells before one ``width -> 1`` layer: no layer depends on the
bin, so the whole network moves.

Heuristic input planes: with ``NetConfig(score_planes="best")`` the network also
reads, as ``b*(k+1)`` more planes, how the ``best`` heuristic ranks every action
(:meth:`~rlpack.heuristics.BestScore.preference`: 1 for its pick, down to ``1/16`` for
its 16th candidate, 0 elsewhere), computed inside the forward pass from the observation
(height map, buffer, action mask) under ``score_rules``. Hand-made input features are
the AlphaGo policy network's practice (Silver et al. 2016, Extended Data Table 2:
liberties, ladders); here they hand the trunk the lookahead terms (capacity, wells,
buffer fit) a stack of 3x3 convs would have to learn. Only what the robot sees enters.
:meth:`PackingNet.with_score_planes` turns a trained network into one that reads them
and still acts exactly as before (their first-layer weights start at zero).

Policy only: :meth:`PackingNet.policy_only` drops the value trunk and head (half the
paper's 128x6 net), for files that only act (greedy, search priors and rollouts;
``save_checkpoint(path, net.policy_only())``, which loads back policy only). Its
``state_value`` raises :class:`NoValueError`.

:class:`PackingNet` holds both parts. ``shared_trunk=False`` (default) gives the
paper's two independent networks in one module; ``shared_trunk=True`` gives the
usual actor-critic with one trunk and two heads.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, bin_size=(6, 5, 8), buffer_size=2, rotations=1)
    >>> net = from_env(env, "tiny")
    >>> td = env.reset()
    >>> logits, value = net(td["height_map"], td["buffer"])
    >>> logits.shape, value.shape   # 2 slots x 2 orientations x 6 x 5 = 120 actions
    (torch.Size([2, 120]), torch.Size([2, 1]))
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from rlpack.envs import core
from rlpack.envs.rules import get_rule
from rlpack.heuristics.best import BestScore

from .features import num_channels, observation_planes


#: value heads of :class:`NetConfig`: bound to the bin size, or pooled over the cells
VALUE_HEADS = ("linear", "pooled")
#: heuristics whose action ranking :class:`NetConfig` ``score_planes`` can add as inputs
#: ("" = none)
SCORE_PLANES = ("", "best")


class NoValueError(ValueError):
    """A network without a value (policy only) was asked for one."""


class ValueHeadBoundError(NoValueError):
    """A network moved to another bin size was asked for a value its linear head cannot give."""


@dataclass(frozen=True)
class NetConfig:
    """Network hyper-parameters (the env's shapes live in :class:`EnvShape`).

    Args:
        width: planes of every 3x3 conv layer (paper: 128).
        depth: conv layers per trunk (paper: 6).
        shared_trunk: one trunk for policy and value (actor-critic) instead of the
            paper's two independent networks.
        value_tanh: squash the value to [-1, 1] with tanh (paper); False for an
            unbounded value (returns of PPO/A2C/ACKTR).
        value_head: ``"linear"`` (paper; a layer over every cell's features, bound
            to the bin size) or ``"pooled"`` (features averaged over the cells, then
            a ``width -> 1`` layer: the whole network runs at any bin size).
        mask_planes: also read the env's ``action_mask`` as ``b*(k+1)`` input planes
            (the support rules' verdict for every item, orientation and FLB cell), so
            the trunk need not re-derive feasibility from the height map.
        score_planes: also read a heuristic's ranking of every action as ``b*(k+1)``
            input planes (one of :data:`SCORE_PLANES`; ``"best"``:
            :meth:`~rlpack.heuristics.BestScore.preference`); computed in the forward
            pass from the height map, buffer and ``action_mask`` (so the net reads the mask).
        score_rules: the support rule set the heuristic scores under (the env's).
        score_prior: also add ``score_prior`` times the ranking to the logits (a fixed
            weight, 0: none), so the policy is a product of the trunk's and the
            heuristic's preferences: with a large weight it starts as the heuristic
            (and samples among its top candidates), and training learns the corrections.

    Examples:
        >>> NetConfig.preset("paper")
        NetConfig(width=128, depth=6, shared_trunk=False, value_tanh=True, value_head='linear', mask_planes=False, score_planes='', score_rules='paper', score_prior=0.0)
        >>> NetConfig.preset("small", shared_trunk=True).shared_trunk
        True
    """

    width: int = 32
    depth: int = 4
    shared_trunk: bool = False
    value_tanh: bool = True
    value_head: str = "linear"
    mask_planes: bool = False
    score_planes: str = ""
    score_rules: str = "paper"
    score_prior: float = 0.0

    def __post_init__(self) -> None:
        if int(self.width) < 1 or int(self.depth) < 1:
            raise ValueError(f"NetConfig width and depth must be >= 1, got width={self.width!r} "
                             f"depth={self.depth!r}")
        if self.value_head not in VALUE_HEADS:
            raise ValueError(f"NetConfig value_head must be one of {VALUE_HEADS}, got "
                             f"{self.value_head!r}")
        if self.score_planes not in SCORE_PLANES:
            raise ValueError(f"NetConfig score_planes must be one of {SCORE_PLANES}, got "
                             f"{self.score_planes!r}")
        get_rule(self.score_rules)  # an unknown rule set fails here, by name
        if self.score_prior and not self.score_planes:
            raise ValueError(f"NetConfig score_prior={self.score_prior!r} needs score_planes "
                             f"(the ranking it weights)")

    @property
    def reads_mask(self) -> bool:
        """Whether the network reads the env's ``action_mask`` (mask or score planes)."""
        return self.mask_planes or bool(self.score_planes)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "NetConfig":
        """A named preset (``"tiny"``, ``"small"`` for CPU, ``"paper"``) with overrides."""
        if name not in PRESETS:
            raise ValueError(f"unknown NetConfig preset {name!r}; choose from {sorted(PRESETS)}")
        return dataclasses.replace(PRESETS[name], **overrides)

    def to_dict(self) -> dict:
        """Plain dict (for checkpoints and logs)."""
        return dataclasses.asdict(self)


PRESETS: dict[str, NetConfig] = {
    "tiny": NetConfig(width=8, depth=2),     # tests: a 4x4x4 bin in seconds
    "small": NetConfig(width=32, depth=4),   # CPU training
    "paper": NetConfig(width=128, depth=6),  # Puche & Lee 2022
}


@dataclass(frozen=True)
class EnvShape:
    """The env quantities a network's shapes depend on: bin, ``b``, ``k``, ``n``.

    Args:
        bin_size: ``(W, L, H)``.
        buffer_size: ``b``, selectable items.
        rotations: ``k`` in {0, 1, 5}; ``k + 1`` orientations per item.
        lookahead: ``n`` visible, not selectable items.

    Examples:
        >>> s = EnvShape((10, 10, 10), buffer_size=3, rotations=1)
        >>> s.in_channels, s.num_actions
        (10, 600)
    """

    bin_size: tuple[int, int, int]
    buffer_size: int = 1
    rotations: int = 0
    lookahead: int = 0

    def __post_init__(self) -> None:
        size = tuple(int(s) for s in self.bin_size)
        if len(size) != 3 or min(size) < 1:
            raise ValueError(f"bin_size must be 3 positive ints (W, L, H), got {self.bin_size!r}")
        object.__setattr__(self, "bin_size", size)
        if int(self.buffer_size) < 1 or int(self.lookahead) < 0:
            raise ValueError(f"need buffer_size >= 1 and lookahead >= 0, got "
                             f"{self.buffer_size!r}, {self.lookahead!r}")
        core.check_rotations(int(self.rotations))

    @classmethod
    def from_env(cls, env: Any) -> "EnvShape":
        """Read the shape of a :class:`~rlpack.envs.PackingEnv` (or a transformed one)."""
        base = env
        while not hasattr(base, "buffer_size") and hasattr(base, "base_env"):
            base = base.base_env
        try:
            return cls(tuple(base.bin_size), int(base.buffer_size), int(base.rotations),
                       int(base.lookahead))
        except AttributeError as err:
            raise TypeError(f"{type(env).__name__} is not a PackingEnv (no {err.name!r})") from None

    @property
    def num_orientations(self) -> int:
        """``k + 1``."""
        return core.check_rotations(self.rotations)

    @property
    def in_channels(self) -> int:
        """Input planes ``1 + 3*(b + n)``."""
        return num_channels(self.buffer_size, self.lookahead)

    @property
    def action_channels(self) -> int:
        """Policy-head channels ``b*(k+1)``."""
        return self.buffer_size * self.num_orientations

    @property
    def num_actions(self) -> int:
        """Flat actions ``b*(k+1)*W*L``."""
        W, L, _ = self.bin_size
        return self.action_channels * W * L

    def to_dict(self) -> dict:
        """Plain dict (for checkpoints and logs)."""
        return dataclasses.asdict(self)


def conv_trunk(in_channels: int, width: int, depth: int) -> nn.Sequential:
    """``depth`` x (3x3 conv, padding 1, ``width`` planes, ReLU); keeps ``W x L``.

    Examples:
        >>> conv_trunk(4, 8, 2)(torch.zeros(1, 4, 5, 3)).shape
        torch.Size([1, 8, 5, 3])
    """
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Conv2d(in_channels if i == 0 else width, width, 3, padding=1), nn.ReLU()]
    return nn.Sequential(*layers)


def _grown(src: Tensor, fresh: Tensor) -> Tensor:
    """``src`` in the leading block of a larger tensor shaped like ``fresh``: the new rows
    keep ``fresh``'s values, and the old rows read the new columns (dim 1) at zero weight,
    so a layer grown so computes what it did on its old inputs and planes."""
    if src.shape == fresh.shape:
        return src
    new = fresh.clone()
    if src.dim() > 1:
        new[:src.shape[0], src.shape[1]:] = 0
    new[tuple(slice(0, n) for n in src.shape)] = src
    return new


class PackingNet(nn.Module):
    """Policy logits and state value for packing observations.

    Inputs are the env's observation tensors with any batch shape ``*`` (also none):
    ``height_map [*, W, L]``, ``buffer [*, b, 3]``, when the shape has lookahead
    ``lookahead [*, n, 3]``, and with ``config.mask_planes`` the ``action_mask
    [*, b*(k+1)*W*L]`` (:func:`~rlpack.models.observation_keys` lists them; pass them
    by those names, or in that order). Outputs: logits ``[*, b*(k+1)*W*L]`` in the env's flat
    action layout (unmasked) and value ``[*, 1]``.

    Args:
        shape: the env's shapes (:meth:`EnvShape.from_env`).
        config: a :class:`NetConfig` or a preset name.

    Examples:
        >>> net = PackingNet(EnvShape((4, 4, 4)), "tiny")
        >>> hm, buf = torch.zeros(4, 4, dtype=torch.long), torch.tensor([[2, 2, 2]])
        >>> net.policy_logits(hm, buf).shape, net.state_value(hm, buf).shape
        (torch.Size([16]), torch.Size([1]))
    """

    def __init__(self, shape: EnvShape, config: NetConfig | str = "small"):
        super().__init__()
        self.shape = shape
        self.config = NetConfig.preset(config) if isinstance(config, str) else config
        W, L, _ = shape.bin_size
        width, depth = self.config.width, self.config.depth
        extra = int(self.config.mask_planes) + int(bool(self.config.score_planes))
        in_channels = shape.in_channels + extra * shape.action_channels
        #: the heuristic behind the score planes (no weights), or None
        self.scorer = (BestScore(shape.bin_size, shape.rotations, backend="auto",
                                 rules=self.config.score_rules)
                       if self.config.score_planes == "best" else None)
        self.policy_trunk = conv_trunk(in_channels, width, depth)
        self.value_trunk = None if self.config.shared_trunk else conv_trunk(in_channels, width, depth)
        self.policy_head = nn.Conv2d(width, shape.action_channels, 1)
        pooled = self.config.value_head == "pooled"
        self.value_head: nn.Linear | None = nn.Linear(width if pooled else width * W * L, 1)
        #: why there is no value (set with ``value_head = None``): "policy-only", or the
        #: training bin ``(W, L, H)`` its linear head is bound to
        self.value_missing: str | tuple[int, int, int] | None = None
        self.compute_dtype: torch.dtype | None = None  # set_precision; not saved with the weights
        self.channels_last = False  # set_precision: the conv weights' layout

    # ------------------------------------------------------------- bin size
    def at_bin_size(self, bin_size: Sequence[int]) -> "PackingNet":
        """This network's weights acting on another bin ``(W, L, H)`` (a new module).

        Trunks and policy head are convolutions and move unchanged; a pooled value
        head moves too. A linear value head is bound to ``W*L`` of the training bin:
        the moved network keeps the policy only and its :meth:`state_value` raises
        :class:`ValueHeadBoundError` (policy-only use: greedy acting, search priors
        and policy rollouts). Its precision setting is kept.

        Examples:
            >>> net = PackingNet(EnvShape((4, 4, 4)), NetConfig.preset("tiny", value_head="pooled"))
            >>> big = net.at_bin_size((9, 7, 8))
            >>> big.policy_logits(torch.zeros(9, 7), torch.ones(1, 3)).shape, big.value_head is not None
            (torch.Size([63]), True)
        """
        shape = dataclasses.replace(self.shape, bin_size=tuple(int(s) for s in bin_size))
        state = self.state_dict()
        bound = self.config.value_head == "linear" and shape.bin_size[:2] != self.shape.bin_size[:2]
        if self.value_head is not None and bound:
            state = {k: v for k, v in state.items() if not k.startswith("value_head.")}
            return self._rebuilt(shape, self.config, state, value_missing=self.shape.bin_size)
        return self._rebuilt(shape, self.config, state)

    def _rebuilt(self, shape: EnvShape, config: NetConfig, state: dict,
                 value_missing: tuple[int, int, int] | None = None) -> "PackingNet":
        """A new network of ``shape`` and ``config`` holding ``state``, without a value
        where this one has none (or, with ``value_missing``, without its head for that
        reason), in this one's mode, device and precision."""
        new = PackingNet(shape, config)
        if self.value_head is None:
            new.value_head, new.value_missing = None, self.value_missing
            if self.value_trunk is None:
                new.value_trunk = None
        elif value_missing is not None:
            new.value_head, new.value_missing = None, value_missing
        new.load_state_dict(state)
        device = next(self.parameters()).device
        return new.to(device).train(self.training).set_precision(self.compute_dtype,
                                                                 self.channels_last)

    def policy_only(self) -> "PackingNet":
        """This network without its value part (a new module sharing the policy's weights):
        the value trunk, when not shared, and the value head are gone; ``state_value``
        raises :class:`NoValueError`. What acting needs, in about half the weights of
        the paper's two-trunk net.

        Examples:
            >>> net = PackingNet(EnvShape((4, 4, 4)), "tiny").policy_only()
            >>> sorted({k.split(".")[0] for k in net.state_dict()})
            ['policy_head', 'policy_trunk']
        """
        moved = PackingNet(self.shape, self.config)
        moved.policy_trunk, moved.policy_head = self.policy_trunk, self.policy_head
        moved.value_trunk = moved.value_head = None
        moved.value_missing = "policy-only"
        moved.compute_dtype, moved.channels_last = self.compute_dtype, self.channels_last
        return moved.train(self.training)

    def with_score_planes(self, name: str = "best", rules: str = "paper",
                          prior: float = 0.0) -> "PackingNet":
        """This network reading a heuristic's ranking planes too (a new module).

        The new planes come after the existing ones; each trunk's first conv gets zero
        weights for them, so with ``prior=0`` logits and values are unchanged until
        training moves them (``prior``: :class:`NetConfig` ``score_prior``, added to the
        logits times the ranking).

        Examples:
            >>> net = PackingNet(EnvShape((4, 4, 4)), NetConfig.preset("tiny", mask_planes=True))
            >>> wide = net.with_score_planes("best")
            >>> hm, buf = torch.zeros(1, 4, 4, dtype=torch.long), torch.tensor([[[2, 2, 2]]])
            >>> mask = torch.ones(1, 16, dtype=torch.bool)
            >>> bool(torch.equal(wide.policy_logits(hm, buf, mask), net.policy_logits(hm, buf, mask)))
            True
        """
        if self.config.score_planes:
            raise ValueError(f"this network already reads score planes "
                             f"({self.config.score_planes!r})")
        config = dataclasses.replace(self.config, score_planes=name, score_rules=rules,
                                     score_prior=float(prior))
        fresh = PackingNet(self.shape, config).state_dict()  # only the first convs grow
        state = {key: _grown(src, fresh[key]) for key, src in self.state_dict().items()}
        return self._rebuilt(self.shape, config, state)

    def widened(self, width: int) -> "PackingNet":
        """This network with ``width`` planes a layer (a new module computing the same).

        Growth with zero outgoing weights (after Net2Net, Chen et al. 2016): every layer
        keeps its weights in its first planes; the new planes get a fresh network's
        initial weights (from torch's global generator) for what they read, and every
        old plane, head and value head that reads a new plane gets a zero weight for it.
        Logits and values are unchanged until training moves them; the zero weights get
        gradients at once (the new planes are active), so training grows them.

        Args:
            width: the new planes a layer, at least this network's.

        Raises:
            ValueError: ``width`` is narrower than this network.

        Examples:
            >>> net = PackingNet(EnvShape((4, 4, 4)), "tiny")
            >>> wide = net.widened(2 * net.config.width)
            >>> hm, buf = torch.zeros(1, 4, 4, dtype=torch.long), torch.tensor([[[2, 2, 2]]])
            >>> bool(torch.allclose(wide.policy_logits(hm, buf), net.policy_logits(hm, buf), atol=1e-6))
            True
        """
        old, width = self.config.width, int(width)
        if width < old:
            raise ValueError(f"widened: width {width} is narrower than this network's {old}")
        config = dataclasses.replace(self.config, width=width)
        state = self.state_dict()
        fresh = PackingNet(self.shape, config).state_dict()
        grown = {}
        for key, src in state.items():
            if key == "value_head.weight":  # [1, planes * cells] (or [1, planes] pooled)
                grown[key] = _grown(src.reshape(1, old, -1),
                                    fresh[key].reshape(1, width, -1)).reshape(fresh[key].shape)
            else:
                grown[key] = _grown(src, fresh[key])
        return self._rebuilt(self.shape, config, grown)

    # ------------------------------------------------------------- precision
    def set_precision(self, dtype: torch.dtype | None,
                      channels_last: bool | None = None) -> "PackingNet":
        """Run the forward passes under ``torch.autocast(dtype)`` (None: plain float32).

        Parameters keep their dtype (float32: the optimiser's master copy), and so do outputs.
        A runtime setting: checkpoints hold the weights only.

        Args:
            dtype: the autocast dtype, or None.
            channels_last: move the conv weights to the channels-last layout; their inputs
                and outputs follow (default: with a dtype, and on a CPU in float32 too). It
                is oneDNN's fast layout: with bfloat16 on CPUs with AMX / AVX-512 BF16 (see
                :mod:`rlpack.models.precision`), and in float32 on an AVX2-only CPU
                (1.4x for forward + backward, 1.6x forward, 64x6 net, batch 150-1500).

        Examples:
            >>> net = PackingNet(EnvShape((4, 4, 4)), "tiny").set_precision(torch.bfloat16)
            >>> net.policy_logits(torch.zeros(2, 4, 4), torch.ones(2, 1, 3)).dtype
            torch.float32
        """
        if channels_last is None:
            channels_last = dtype is not None or next(self.parameters()).device.type == "cpu"
        self.compute_dtype, self.channels_last = dtype, channels_last
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        for conv in (m for m in self.modules() if isinstance(m, nn.Conv2d)):
            for p in conv.parameters():
                if p.dim() == 4:
                    p.data = p.data.contiguous(memory_format=fmt)
        return self

    def _autocast(self, x: Tensor) -> contextlib.AbstractContextManager:
        if self.compute_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(x.device.type, dtype=self.compute_dtype)

    # ------------------------------------------------------------ parameters
    def policy_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters the logits depend on (the trunk too, when shared)."""
        yield from self.policy_trunk.parameters()
        yield from self.policy_head.parameters()

    def value_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters the value depends on (the trunk too, when shared); none without a value."""
        if self.value_head is not None:
            yield from (self.value_trunk or self.policy_trunk).parameters()
            yield from self.value_head.parameters()

    # --------------------------------------------------------------- forward
    def planes(self, height_map: Tensor, buffer: Tensor, *extra: Tensor | None,
               lookahead: Tensor | None = None,
               action_mask: Tensor | None = None) -> tuple[Tensor, torch.Size]:
        """Input planes flattened to ``[B, C, W, L]`` and the original batch shape.

        ``extra`` are the observation keys after the buffer, in
        :func:`~rlpack.models.observation_keys` order (the lookahead when the shape has
        one, then the action mask when ``config.mask_planes``); or pass them by name.
        """
        if extra:
            names = (["lookahead"] if self.shape.lookahead else []) + (
                ["action_mask"] if self.config.reads_mask else [])
            if len(extra) > len(names) and not all(e is None for e in extra[len(names):]):
                raise ValueError(f"this network reads {['height_map', 'buffer'] + names}, "
                                 f"got {2 + len(extra)} inputs")
            given = dict(zip(names, extra))
            lookahead = given.get("lookahead", lookahead)
            action_mask = given.get("action_mask", action_mask)
        W, L, H = self.shape.bin_size
        b, n = self.shape.buffer_size, self.shape.lookahead
        if tuple(height_map.shape[-2:]) != (W, L):
            raise ValueError(f"height_map must end in (W, L) = {(W, L)}, got shape "
                             f"{tuple(height_map.shape)}")
        if buffer.dim() < 2 or buffer.shape[-2] != b:
            raise ValueError(f"buffer must be [*, {b}, 3] for buffer_size {b}, got shape "
                             f"{tuple(buffer.shape)}")
        if n and (lookahead is None or lookahead.dim() < 2 or lookahead.shape[-2] != n):
            got = None if lookahead is None else tuple(lookahead.shape)
            raise ValueError(f"this network reads lookahead [*, {n}, 3], got {got}")
        dtype = self.policy_head.weight.dtype
        x = observation_planes(height_map, buffer, lookahead if n else None, height=H, dtype=dtype)
        batch = x.shape[:-3]
        if self.config.reads_mask:
            channels = self.shape.action_channels
            if action_mask is None or action_mask.shape[-1] != channels * W * L:
                got = None if action_mask is None else tuple(action_mask.shape)
                raise ValueError(f"this network reads action_mask [*, {channels * W * L}] "
                                 f"(NetConfig mask_planes / score_planes), got {got}")
            parts = [x]
            if self.config.mask_planes:
                parts.append(action_mask.reshape(*batch, channels, W, L).to(dtype))
            if self.scorer is not None:
                parts.append(self._score_planes(height_map, buffer, action_mask)
                             .reshape(*batch, channels, W, L).to(dtype))
            x = torch.cat(parts, dim=-3)
        # no explicit layout change: a conv whose weight is channels-last takes its input and
        # returns its output in that layout (and an explicit one would break under vmap)
        return x.reshape(-1, *x.shape[-3:]), batch

    def _score_planes(self, height_map: Tensor, buffer: Tensor, action_mask: Tensor) -> Tensor:
        """The scorer's ranking of every action, ``[B, A]`` (no gradient: a function of the input)."""
        W, L, _ = self.shape.bin_size
        hm = height_map.reshape(-1, W, L).long()
        td = TensorDict({"height_map": hm,
                         "buffer": buffer.reshape(-1, *buffer.shape[-2:]).long(),
                         "action_mask": action_mask.reshape(hm.shape[0], -1).bool()},
                        batch_size=[hm.shape[0]])
        with torch.no_grad():
            return self.scorer.preference(td)

    def _logits(self, features: Tensor, batch: torch.Size, x: Tensor) -> Tensor:
        logits = self.policy_head(features).flatten(1)
        if self.config.score_prior:  # the ranking planes are the input's last b*(k+1)
            ranking = x[:, -self.shape.action_channels:].flatten(1).float()
            logits = logits.float() + self.config.score_prior * ranking
        return logits.reshape(*batch, self.shape.num_actions)

    def _value(self, features: Tensor, batch: torch.Size) -> Tensor:
        if self.value_missing == "policy-only":
            raise NoValueError("this network is policy only (saved without its value trunk "
                               "and head): it acts, it has no state value")
        if self.value_head is None:
            W, L, _ = self.value_missing
            raise ValueHeadBoundError(
                f"this network's value head is a linear layer over the {W}x{L} cells it was "
                f"trained on; moved to {self.shape.bin_size[0]}x{self.shape.bin_size[1]} it "
                f"acts with its policy only (train with NetConfig(value_head='pooled') for a "
                f"value at any bin size)")
        pooled = self.config.value_head == "pooled"
        v = self.value_head(features.mean(dim=(-2, -1)) if pooled else features.flatten(1))
        if self.config.value_tanh:
            v = torch.tanh(v)
        return v.reshape(*batch, 1)

    def policy_logits(self, height_map: Tensor, buffer: Tensor, *extra: Tensor | None,
                     lookahead: Tensor | None = None, action_mask: Tensor | None = None) -> Tensor:
        """Unmasked logits ``[*, b*(k+1)*W*L]`` in the env's flat action layout."""
        x, batch = self.planes(height_map, buffer, *extra, lookahead=lookahead,
                               action_mask=action_mask)
        with self._autocast(x):
            return self._logits(self.policy_trunk(x), batch, x).to(x.dtype)

    def state_value(self, height_map: Tensor, buffer: Tensor, *extra: Tensor | None,
                   lookahead: Tensor | None = None, action_mask: Tensor | None = None) -> Tensor:
        """Value ``[*, 1]`` (in [-1, 1] when ``value_tanh``)."""
        x, batch = self.planes(height_map, buffer, *extra, lookahead=lookahead,
                               action_mask=action_mask)
        with self._autocast(x):
            return self._value((self.value_trunk or self.policy_trunk)(x), batch).to(x.dtype)

    def forward(self, height_map: Tensor, buffer: Tensor, *extra: Tensor | None,
               lookahead: Tensor | None = None, action_mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(logits, value)``; a shared trunk runs once."""
        x, batch = self.planes(height_map, buffer, *extra, lookahead=lookahead,
                               action_mask=action_mask)
        with self._autocast(x):
            h = self.policy_trunk(x)
            v = h if self.value_trunk is None else self.value_trunk(x)
            return self._logits(h, batch, x).to(x.dtype), self._value(v, batch).to(x.dtype)


def from_env(env: Any, config: NetConfig | str = "small", device: str | torch.device | None = None,
             ) -> PackingNet:
    """Build a :class:`PackingNet` for an env's bin, ``b``, ``k`` and lookahead.

    Args:
        env: a :class:`~rlpack.envs.PackingEnv` (or a TransformedEnv around one).
        config: a :class:`NetConfig` or preset name (``"tiny"``, ``"small"``, ``"paper"``).
        device: where to put the parameters (default: the env's device).

    Examples:
        >>> from rlpack.envs import PackingEnv
        >>> net = from_env(PackingEnv(bin_size=(4, 4, 4), size_range=(1, 2)), "tiny")
        >>> net.shape.num_actions
        16
    """
    net = PackingNet(EnvShape.from_env(env), config)
    return net.to(device if device is not None else getattr(env, "device", None) or "cpu")


def parameter_count(module: nn.Module) -> int:
    """Number of distinct parameters (shared ones counted once).

    Examples:
        >>> parameter_count(nn.Linear(3, 2))
        8
    """
    return sum(p.numel() for p in module.parameters())


__all__: Sequence[str] = ("EnvShape", "NetConfig", "PRESETS", "PackingNet", "VALUE_HEADS",
                          "NoValueError", "ValueHeadBoundError", "conv_trunk", "from_env", "parameter_count")
