"""PackingEnv: the batched TorchRL environment of online 3D bin packing with a buffer.

The robot sees a height map of the bin, the ``b`` buffered items (it may pick
any of them and turn it into one of ``k+1`` orientations) and optionally ``n``
lookahead items it cannot pick yet. Every placement is final. The env is
stateless in the TorchRL sense: every quantity needed to go on lives in the
TensorDict, so a planner can copy a state and step it.

TensorDict keys (batch ``[N]``):

    observation (what a fair policy may read)
        height_map      [N, W, L]       int64, column heights
        buffer          [N, b, 3]       int64 item sizes (w, l, h); zeros = empty slot
        lookahead       [N, n, 3]       int64, only when lookahead n > 0
        action_mask     [N, b*(k+1)*W*L] bool, feasible flat actions
        packed_items    [N]             int64, items placed so far
        packed_volume   [N]             int64, cells filled so far
        placed_item, placed_size, placed_position
                        [N], [N, 3], [N, 3]  the last placement: sequence index of
                        the item (-1 at reset), its size as placed, its FLB (x, y, z)
    state (hidden: the items the robot cannot see; planners in oracle mode only)
        sequence        [N, T, 3]       int64, the row's whole sequence, zero-padded
        cursor          [N]             int64, index of the next item to enter
        buffer_index    [N, b]          int64, sequence index of each slot's item (-1 empty)
        sequence_id     [N]             int64, which sequence of the source the row holds
    action              [N]             int64 flat index ((slot*(k+1)+o)*W + x)*L + y
    reward              [N, 1]          float32, 10 * V_item / V_bin
    done, terminated    [N, 1]          bool

The action spec is a ``Categorical`` whose ``mask`` is kept equal to the latest
``action_mask`` the env wrote (``update_mask`` after every reset and step of all
``N`` rows; all True in finished rows, see :func:`spec_mask`), so ``rand_action``,
``env.rollout()`` without a policy, ``check_env_specs`` and TorchRL's ``ActionMask``
transform see only feasible actions, also through a ``TransformedEnv`` (whose spec
clones share the mask, :class:`LiveMaskCategorical`). To sample for a copied state
instead, restore it first (``env.reset(td, set_state=True)``). Over ``SerialEnv`` /
``ParallelEnv`` append :class:`rlpack.envs.ActionMask` to the batched env: its own
action spec cannot see the workers' masks. ``step`` trusts ``action_mask`` and
``buffer`` as the env wrote them (it does not recompute them); a state restored with
``reset(td, set_state=True)`` is checked once, at restore time.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=4, buffer_size=3, rotations=1, generator="rs", seed=0)
    >>> td = env.rollout(200, break_when_all_done=True)
    >>> bool(td["next", "done"][:, -1].all())
    True
"""

from __future__ import annotations

import os
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import core
from .rules import SupportRule, get_rule, rule_name
from .sources import GeneratorSource, ItemSource, SequenceSource

STATE_KEYS = ("sequence", "cursor", "buffer_index", "sequence_id")


class _SharedMask:
    """One mutable slot for a mask, shared by a spec and its clones."""

    __slots__ = ("value",)

    def __init__(self, value: Tensor | None = None):
        self.value = value


class LiveMaskCategorical(Categorical):
    """A ``Categorical`` action spec whose clones share its mask.

    A ``TransformedEnv`` works on a clone of its base env's specs; with a plain
    ``Categorical`` that clone keeps the mask of the moment it was made. Here
    ``update_mask`` on the env's spec is seen by every clone, so ``rand_action`` of a
    ``TransformedEnv`` (any transforms) samples feasible actions too. (``expand``, ``to``
    and indexing make independent specs, e.g. in ``SerialEnv``: see
    :class:`rlpack.envs.ActionMask`.)
    """

    def __init__(self, *args, **kwargs):
        object.__setattr__(self, "_shared", _SharedMask())
        super().__init__(*args, **kwargs)

    @property
    def mask(self) -> Tensor | None:  # noqa: D102
        return self._shared.value

    @mask.setter
    def mask(self, value: Tensor | None) -> None:
        self._shared.value = value

    def clone(self) -> LiveMaskCategorical:
        out = super().clone()
        object.__setattr__(out, "_shared", self._shared)
        return out


def spec_mask(action_mask: Tensor) -> Tensor:
    """The action spec's mask for an ``action_mask``: the same, but all True in rows where no
    action is feasible (finished rows, whose step is a no-op), so sampling never fails.

    Examples:
        >>> spec_mask(torch.tensor([[True, False], [False, False]])).tolist()
        [[True, False], [True, True]]
    """
    return action_mask | ~action_mask.any(-1, keepdim=True)


class PackingEnv(EnvBase):
    """Batched online 3D bin packing with an item buffer, rotations and lookahead.

    Args:
        batch_size: number of bins ``N`` stepped together.
        bin_size: ``(W, L, H)`` in grid cells.
        buffer_size: ``b >= 1`` items the robot may choose from.
        rotations: ``k`` in {0, 1, 5}: none, 90 degrees about z (the paper), or all
            six axis-aligned orientations (see :data:`rlpack.envs.core.ORIENTATIONS`).
        lookahead: ``n >= 0`` further items that are visible but not selectable.
        rules: support rule name (``"paper"``, ``"zhao2021"``, ``"full"``) or a callable,
            see :mod:`rlpack.envs.rules`.
        sequences: a list of sequences, a ``[S, T, 3]`` tensor or a path to a sequence
            file (Zhao ``.pt`` or JSON). Row ``i`` takes sequence ``i`` at the first
            reset; later resets take the next unused one (wrapping around).
        generator: ``"rs"``, ``"cut1"`` or ``"cut2"``, used when ``sequences`` is None.
        seed: seed of the generator stream. ``rand_action`` samples the action spec
            (its mask is the latest output's ``action_mask``) with torch's global RNG.
        size_range: ``(min, max)`` item side for generators, in cells (ints) or as
            fractions of the bin (floats); ``None``: (2, 5) at 10 scaled to the bin.
        sequence_length: items per RS sequence for the generator.
        invalid_action: ``"raise"`` (a ``ValueError`` naming row and action) or
            ``"terminate"`` (the row ends, state kept, reward 0).
        backend: mask backend, ``"auto"`` | ``"numba"`` | ``"torch"``.
        device: torch device.
    """

    _supports_set_state = True
    # reset(td, set_state=True) may restore a finished row (planners copy any state)
    _allow_done_after_reset = True
    batch_locked = True

    def __init__(
        self,
        batch_size: int = 1,
        bin_size: Sequence[int] = (10, 10, 10),
        buffer_size: int = 1,
        rotations: int = 0,
        lookahead: int = 0,
        rules: str | SupportRule = "paper",
        sequences: Sequence | Tensor | str | os.PathLike | None = None,
        generator: str | None = None,
        seed: int = 0,
        size_range: Sequence[int] | Sequence[float] | None = None,
        sequence_length: int = 100,
        invalid_action: str = "raise",
        backend: str = "auto",
        device: str | torch.device = "cpu",
    ):
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
        bin_size = tuple(int(s) for s in bin_size)
        if len(bin_size) != 3 or min(bin_size) < 1:
            raise ValueError(f"bin_size must be 3 positive ints (W, L, H), got {bin_size!r}")
        if int(buffer_size) < 1:
            raise ValueError(f"buffer_size must be >= 1, got {buffer_size!r}")
        if int(lookahead) < 0:
            raise ValueError(f"lookahead must be >= 0, got {lookahead!r}")
        if invalid_action not in ("raise", "terminate"):
            raise ValueError(f"invalid_action must be 'raise' or 'terminate', got {invalid_action!r}")
        self.num_orientations = core.check_rotations(int(rotations))
        get_rule(rules)  # fail early on an unknown name
        if backend not in ("auto", "numba", "torch"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
        super().__init__(batch_size=torch.Size([int(batch_size)]), device=device)
        self.bin_size = bin_size
        self.buffer_size = int(buffer_size)
        self.rotations = int(rotations)
        self.lookahead = int(lookahead)
        self.rules = rules
        self.invalid_action = invalid_action
        self.backend = backend
        # render() helpers (latest output, a lazily made figure); a plain dict, because
        # setting module attributes in the hot path costs more than the whole step
        self._latest: dict = {}
        if sequences is not None and generator is not None:
            raise ValueError("give either sequences or generator, not both")
        if sequences is not None:
            self.source: ItemSource = SequenceSource(sequences, bin_size)
        else:
            self.source = GeneratorSource(generator or "rs", seed, bin_size, size_range,
                                          sequence_length)
        self.num_actions = core.num_actions(bin_size, self.buffer_size, self.rotations)
        self._make_specs()
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        N, (W, L, H) = self.batch_size[0], self.bin_size
        b, n, T = self.buffer_size, self.lookahead, self.source.max_length
        side = max(W, L, H)
        long = dict(dtype=torch.long, device=self.device)
        obs = dict(
            height_map=Bounded(0, H, shape=(N, W, L), **long),
            buffer=Bounded(0, side, shape=(N, b, 3), **long),
            action_mask=Binary(n=self.num_actions, shape=(N, self.num_actions), dtype=torch.bool,
                               device=self.device),
            packed_items=Unbounded(shape=(N,), **long),
            packed_volume=Unbounded(shape=(N,), **long),
            placed_item=Bounded(-1, max(T - 1, 0), shape=(N,), **long),
            placed_size=Bounded(0, side, shape=(N, 3), **long),
            placed_position=Bounded(0, side, shape=(N, 3), **long),
            sequence=Bounded(0, side, shape=(N, T, 3), **long),
            cursor=Bounded(0, T, shape=(N,), **long),
            buffer_index=Bounded(-1, max(T - 1, 0), shape=(N, b), **long),
            sequence_id=Unbounded(shape=(N,), **long),
        )
        if n:
            obs["lookahead"] = Bounded(0, side, shape=(N, n, 3), **long)
        self.observation_spec = Composite(obs, shape=(N,), device=self.device)
        self.action_spec = LiveMaskCategorical(self.num_actions, shape=(N,), dtype=torch.long,
                                       device=self.device,
                                       mask=torch.ones(N, self.num_actions, dtype=torch.bool,
                                                       device=self.device))
        self.reward_spec = Unbounded(shape=(N, 1), dtype=torch.float32, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator(device=self.device)  # seeded; for callers (checkpointed by algorithms)
        self.rng.manual_seed(0 if seed is None else int(seed))

    # ------------------------------------------------------------ observation
    def _mask(self, height_map: Tensor, buffer: Tensor) -> Tensor:
        """Flat action mask ``[N, b*(k+1)*W*L]`` for the buffered items."""
        sizes = core.orient(buffer, self.rotations).flatten(1, 2)  # [N, b*(k+1), 3]
        mask = core.feasible_mask(height_map, sizes, self.bin_size[2], self.rules, self.backend)
        return mask.flatten(1)

    def _lookahead(self, sequence: Tensor, cursor: Tensor) -> Tensor:
        T = sequence.shape[1]
        idx = cursor[:, None] + torch.arange(self.lookahead, device=sequence.device)
        items = sequence.gather(1, idx.clamp(max=max(T - 1, 0))[..., None].expand(-1, -1, 3))
        return torch.where((idx < T)[..., None], items, 0)

    def _observe(self, state: dict) -> dict:
        """Add the observation derived from the state: action mask and lookahead."""
        state["action_mask"] = self._mask(state["height_map"], state["buffer"])
        if self.lookahead:
            state["lookahead"] = self._lookahead(state["sequence"], state["cursor"])
        return state

    def _tensordict(self, entries: dict) -> TensorDict:
        # every entry was built here with one batch size (any, not only the env's) and device
        rows = torch.Size(entries["height_map"].shape[:1])
        out = TensorDict._new_unsafe(entries, batch_size=rows, device=self.device)
        self._latest["output"] = out  # only for render() without a tensordict; never read by step
        if rows == self.batch_size:  # the env's own rows (planners step other batch sizes)
            self.full_action_spec["action"].update_mask(spec_mask(entries["action_mask"]))
        return out

    def observe(self, state: dict | TensorDictBase) -> TensorDict:
        """A complete env TensorDict (mask, lookahead, ``done``) from state tensors.

        Works for any number of rows, like :meth:`_step`, so planners can build and
        step batches of copied states of another size than the env's.

        Args:
            state: ``height_map``, ``buffer``, the counters, the ``placed_*`` keys and the
                hidden state keys (see the module docstring), each with a leading row dim.
        """
        keys = ("height_map", "buffer", "packed_items", "packed_volume", "placed_item",
                "placed_size", "placed_position") + STATE_KEYS
        missing = [k for k in keys if k not in state.keys()]
        if missing:
            raise ValueError(f"a state needs the keys {missing}")
        out = self._observe({k: state[k] for k in keys})
        out["done"] = ~out["action_mask"].any(-1, keepdim=True)
        out["terminated"] = out["done"].clone()
        return self._tensordict(out)

    # ------------------------------------------------------------------ reset
    def _initial_state(self, sequence: Tensor, sequence_id: Tensor) -> dict:
        """Fresh rows holding ``sequence [M, T, 3]``: empty bin, first b items buffered."""
        M, T = sequence.shape[:2]
        W, L, _ = self.bin_size
        b = self.buffer_size
        dev = sequence.device
        head = torch.nn.functional.pad(sequence[:, :b], (0, 0, 0, max(0, b - T)))
        present = head.ne(0).any(-1)
        buffer = head * present[..., None]
        slots = torch.arange(b, device=dev).expand(M, b)
        zeros = torch.zeros(M, dtype=torch.long, device=dev)
        return dict(
            height_map=torch.zeros(M, W, L, dtype=torch.long, device=dev),
            buffer=buffer,
            buffer_index=torch.where(present, slots, -1),
            sequence=sequence,
            cursor=present.sum(-1),
            sequence_id=sequence_id,
            packed_items=zeros,
            packed_volume=zeros.clone(),
            placed_item=zeros - 1,
            placed_size=torch.zeros(M, 3, dtype=torch.long, device=dev),
            placed_position=torch.zeros(M, 3, dtype=torch.long, device=dev),
        )

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if kwargs.get("set_state"):
            return self._restore(tensordict)
        N = self.batch_size[0]
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            rows = torch.arange(N, device=self.device)
        else:
            rows = reset.reshape(N).nonzero().squeeze(-1).to(self.device)
        if len(rows) == 0:  # nothing selected: keep every row as it is
            return self._restore(tensordict)
        sequence, ids = self.source.take(len(rows))
        fresh = self._initial_state(sequence.to(self.device), ids.to(self.device))
        if len(rows) == N:
            state = fresh
        else:  # partial reset: torchrl keeps the other rows; fill them with any valid value
            state = {key: fresh[key][:1].expand(N, *fresh[key].shape[1:]).clone() for key in fresh}
            for key in fresh:
                state[key][rows] = fresh[key]
        out = self._observe(state)
        old = self.full_action_spec["action"].mask
        if len(rows) < N and old is not None and old.shape == out["action_mask"].shape:
            # the other rows' masks as they were, so transforms that read this output (TorchRL's
            # ActionMask) and the action spec stay right for every row
            fresh_mask = out["action_mask"][rows]
            out["action_mask"] = old.clone()
            out["action_mask"][rows] = fresh_mask
        out["done"] = torch.zeros(N, 1, dtype=torch.bool, device=self.device)
        out["terminated"] = out["done"].clone()
        return self._tensordict(out)

    def _restore(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``reset(td, set_state=True)``: continue from the state stored in ``td``."""
        if tensordict is None:
            raise ValueError("reset(set_state=True) needs a tensordict holding the state")
        try:
            self.check_state(tensordict)
            return self.observe(tensordict.clone())
        except ValueError as err:
            raise ValueError(f"reset(set_state=True): {err}") from None

    def check_state(self, state: TensorDictBase) -> None:
        """Check a state before it is restored: shapes, ranges, and that ``buffer`` holds the
        ``sequence`` items that ``buffer_index`` names, in any orientation (zeros where it
        is -1). ``step`` then reads the item sizes from ``buffer``.

        Raises:
            ValueError: naming the key (and the row) that is wrong.
        """
        keys = ("height_map", "buffer") + STATE_KEYS
        missing = [k for k in keys if k not in state.keys()]
        if missing:
            raise ValueError(f"a state needs the keys {missing}")
        (W, L, H), b = self.bin_size, self.buffer_size
        hm, buffer, seq = state.get("height_map"), state.get("buffer"), state.get("sequence")
        cursor, index = state.get("cursor"), state.get("buffer_index")
        M = hm.shape[0] if hm.dim() else 0
        want = {"height_map": (M, W, L), "buffer": (M, b, 3), "buffer_index": (M, b), "cursor": (M,)}
        for key, shape in want.items():
            if tuple(state.get(key).shape) != shape:
                raise ValueError(f"{key} has shape {list(state.get(key).shape)}, expected {list(shape)}")
        if seq.dim() != 3 or seq.shape[0] != M or seq.shape[2] != 3:
            raise ValueError(f"sequence has shape {list(seq.shape)}, expected [{M}, T, 3]")
        T = seq.shape[1]

        def first_bad(bad: Tensor, what: str) -> None:
            if bool(bad.any()):
                row = int(bad.reshape(M, -1).any(-1).nonzero()[0])
                raise ValueError(f"{what} in batch row {row}")

        first_bad((hm < 0) | (hm > H), f"height_map outside 0..{H}")
        first_bad((cursor < 0) | (cursor > T), f"cursor outside 0..{T} (the sequence length)")
        first_bad((index < -1) | (index >= T), f"buffer_index outside -1..{T - 1}")
        first_bad((index >= cursor[:, None]), "buffer_index names an item at or after the cursor")
        items = seq.gather(1, index.clamp(min=0)[..., None].expand(-1, -1, 3))
        expected = torch.where((index >= 0)[..., None], items, 0)
        # a turned item (e.g. a symmetry image) is the same item: compare the sorted sides
        differ = (buffer.sort(-1).values != expected.sort(-1).values).any(-1)
        first_bad(differ, "buffer does not hold the sequence items that buffer_index names "
                          "(in any orientation; zeros where it is -1)")

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        W, L, H = self.bin_size
        hm = tensordict.get("height_map")
        buffer = tensordict.get("buffer")
        mask = tensordict.get("action_mask")
        action = tensordict.get("action", None)
        if action is None:
            raise ValueError("step needs an 'action' entry: one flat action index per batch row")
        if action.dtype.is_floating_point or action.dtype.is_complex or action.dtype == torch.bool:
            raise ValueError(f"action must be an integer tensor (flat action indices), got dtype "
                             f"{action.dtype}")
        action = action.reshape(-1).long()
        done = tensordict.get("done", None)
        live = torch.ones_like(action, dtype=torch.bool) if done is None else ~done.reshape(-1)

        ok = (action >= 0) & (action < self.num_actions)
        ok = ok & mask.gather(1, action.clamp(0, self.num_actions - 1)[:, None]).squeeze(1)
        bad = live & ~ok
        if self.invalid_action == "terminate":
            live = live & ok  # refused rows end, their state kept
        # the step's one read-back (a host sync on a GPU): any refused action, all rows live
        any_bad, all_live = torch.stack([bad.any(), live.all()]).tolist()
        if any_bad and self.invalid_action == "raise":
            row = int(bad.nonzero()[0])
            raise ValueError(
                f"infeasible or out-of-range action {int(action[row])} in batch row {row} "
                f"(valid actions are 0..{self.num_actions - 1} with action_mask True)")

        slot, o, x, y = core.decode_action(action.clamp(0, self.num_actions - 1),
                                           bin_size=self.bin_size, rotations=self.rotations)
        rows = torch.arange(len(action), device=action.device)
        item = buffer[rows, slot]  # [N, 3] as stored in the state
        size = core.orient(item, self.rotations)[rows, o]
        new_hm, z = core.place(hm, size, x, y)

        # the next sequence item takes the freed slot
        sequence = tensordict.get("sequence")
        cursor = tensordict.get("cursor")
        T = sequence.shape[1]
        incoming = sequence[rows, cursor.clamp(max=max(T - 1, 0))]
        has_next = (cursor < T) & incoming.ne(0).any(-1)
        incoming = torch.where(has_next[:, None], incoming, 0)
        buffer_index = tensordict.get("buffer_index")
        placed_item = buffer_index[rows, slot]
        new_buffer = buffer.clone()
        new_buffer[rows, slot] = incoming
        new_index = buffer_index.clone()
        new_index[rows, slot] = torch.where(has_next, cursor, -1)
        new_cursor = cursor + has_next.long()

        volume = size.prod(-1)
        state = dict(
            height_map=new_hm, buffer=new_buffer, buffer_index=new_index, sequence=sequence,
            cursor=new_cursor, sequence_id=tensordict.get("sequence_id"),
            packed_items=tensordict.get("packed_items") + 1,
            packed_volume=tensordict.get("packed_volume") + volume,
            placed_item=placed_item, placed_size=size,
            placed_position=torch.stack([x, y, z], -1),
        )
        if not all_live:  # done (or refused) rows keep their state
            for key, value in state.items():
                if key not in ("sequence", "sequence_id"):
                    keep = live.reshape(-1, *([1] * (value.dim() - 1)))
                    state[key] = torch.where(keep, value, tensordict.get(key))
            volume = torch.where(live, volume, 0)
        out = self._observe(state)
        out["reward"] = (volume.float() * (10.0 / (W * L * H)))[:, None]
        out["done"] = (~out["action_mask"].any(-1) | ~live)[:, None]
        out["terminated"] = out["done"].clone()
        return self._tensordict(out)

    # ---------------------------------------------------------------- helpers
    def render(self, tensordict: TensorDictBase | None = None, row: int = 0, **kwargs):
        """RGB frame ``[H, W, 3]`` uint8 of one row's bin (its height map as columns).

        Without ``tensordict`` it draws the env's latest output. One matplotlib figure
        is made lazily and reused (headless). For videos use TorchRL's
        ``PixelRenderTransform(pass_tensordict=True)``; for per-item boxes of whole
        episodes use :func:`rlpack.viz.write_episode_gif` on the placements.

        Args:
            tensordict: a state of this env (batch ``[N]``), or None.
            row: which batch row to draw.
            **kwargs: ``title=...`` passed to :meth:`rlpack.viz.FrameRenderer.render`.
        """
        td = tensordict if tensordict is not None else self._latest.get("output")
        if td is None:
            raise RuntimeError("render() needs a tensordict or a previous reset()/step()")
        if not 0 <= row < self.batch_size[0]:
            raise ValueError(f"row must be in 0..{self.batch_size[0] - 1}, got {row}")
        if "renderer" not in self._latest:
            from rlpack.viz.frames import FrameRenderer

            self._latest["renderer"] = FrameRenderer(self.bin_size)
        height_map = td.get("height_map")
        return self._latest["renderer"].render(height_map=height_map.reshape(-1, *height_map.shape[-2:])[row].cpu(),
                                     **kwargs)

    @property
    def rule_name(self) -> str:
        """Printable name of the support rule set."""
        return rule_name(self.rules)

    def utilization(self, tensordict: TensorDictBase) -> Tensor:
        """Packed volume over bin volume, ``[N]`` float in [0, 1]."""
        W, L, H = self.bin_size
        return tensordict.get("packed_volume").float() / (W * L * H)
