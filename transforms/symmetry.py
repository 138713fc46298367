"""The symmetry group of the bin (the dihedral group D4) acting on packing data.

The group itself lives in :mod:`rlpack.transforms.group` and the prepared index
gathers in :mod:`rlpack.transforms.gathers`; this module holds the entry names
(:class:`SymmetryKeys`) and :func:`apply_symmetry`, and re-exports the group's names.

A packing state is a height map ``[W, L]`` plus lists of item sizes; an action
places an (oriented) item with its front-left-bottom (FLB) corner on a cell.
Rotating or mirroring the bin about the vertical axis maps a packing problem to
an equivalent one, so every training sample yields up to 8 equivalent samples
(Puche & Lee 2022, "Data augmentation"). The action maps do not simply rotate
with the height map: the FLB corner of the item's image is another corner of
the original item, so the maps shift by the item's footprint, and the
orientation channels permute where a quarter turn swaps the item's width and
length.

Group elements are integers ``g`` in ``0..7``:

* ``g = 0..3`` rotate the ``(x, y)`` plane by ``g`` quarter turns
  counter-clockwise: a point ``(x, y)`` of a ``W x L`` bin goes to
  ``(L - y, x)`` of an ``L x W`` bin per turn;
* ``g = 4..7`` apply the rotation ``g - 4`` and then mirror x:
  ``(x, y) -> (W' - x, y)`` where ``W'`` is the x extent after the rotation.

Odd quarter turns (``g`` in ``{1, 3, 5, 7}``) swap the bin's shape from
``[W, L]`` to ``[L, W]``; for rectangular bins only ``{0, 2, 4, 6}`` keep it.

Data layout (the documented TensorDict contract, root keys, any batch dims
``*B``):

* ``height_map``: ``[*B, W, L]`` integer heights, x index first;
* ``buffer``: ``[*B, b, 3]`` item sizes ``(w, l, h)``; all-zero rows are
  empty slots. ``lookahead`` ``[*B, n, 3]`` and ``sequence`` ``[*B, T, 3]``
  hold item sizes the same way;
* ``action_mask`` (bool) / ``mcts_policy`` (float): ``[*B, b*(k+1)*W*L]``
  flat (``[*B, b, k+1, W, L]`` is accepted too);
* ``action``: ``[*B]`` flat index ``((slot*(k+1) + o)*W + x)*L + y``;
* ``placed_size`` / ``placed_position``: ``[*B, 3]``, the env's record of the
  last placement (oriented size, FLB ``(x, y, z)``), when present;
* orientation ``o`` of an item of size ``d`` has size ``d[ORIENTATIONS[k][o]]``
  (the table of :mod:`rlpack.envs.core`).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from rlpack.transforms import apply_symmetry
    >>> td = TensorDict(
    ...     height_map=torch.zeros(4, 4, dtype=torch.long),
    ...     buffer=torch.tensor([[2, 1, 1]]),
    ...     action=torch.tensor(0),  # slot 0, o=0, FLB (0, 0)
    ... )
    >>> out = apply_symmetry(td, 1, bin_size=(4, 4, 4), rotations=0)
    >>> out["buffer"].tolist()  # a quarter turn swaps w and l
    [[1, 2, 1]]
    >>> divmod(out["action"].item(), 4)  # the 2x1 box [0,2)x[0,1) -> [3,4)x[0,2)
    (3, 0)
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from .gathers import Elements, apply_action, apply_maps, apply_position, lead_dims, swap_wl, tables
from .group import (
    ELEMENT_NAMES,
    INVERSE_TABLE,
    MULTIPLICATION_TABLE,
    NUM_ELEMENTS,
    allowed_elements,
    compose,
    inverse,
    linear_part,
    orientation_permutation,
    orientation_table,
    swaps_axes,
    transformed_bin_size,
)

__all__ = [
    "NUM_ELEMENTS",
    "ELEMENT_NAMES",
    "MULTIPLICATION_TABLE",
    "INVERSE_TABLE",
    "SymmetryKeys",
    "compose",
    "inverse",
    "swaps_axes",
    "allowed_elements",
    "transformed_bin_size",
    "orientation_table",
    "orientation_permutation",
    "linear_part",
    "apply_symmetry",
]


@dataclasses.dataclass(frozen=True)
class SymmetryKeys:
    """Names of the entries the group acts on (defaults: the rlpack contract).

    Attributes:
        height_map: ``[*B, W, L]`` height map.
        buffer: ``[*B, b, 3]`` buffer item sizes; also gives the footprints
            needed by the action maps and the action.
        lookahead: ``[*B, n, 3]`` lookahead item sizes.
        sequence: ``[*B, T, 3]`` the env's record of the item sequence.
        action_mask: flat (or ``[*B, b, k+1, W, L]``) boolean action mask.
        mcts_policy: same layout, probability target.
        action: ``[*B]`` flat action index.
        placed_size: ``[*B, 3]`` oriented size of the last placed box (``w, l``
            swap for odd quarter turns); ``None`` to leave it alone.
        placed_position: ``[*B, 3]`` FLB ``(x, y, z)`` of that box; moves to
            the image box's FLB (needs ``placed_size``; an all-zero size, i.e.
            nothing placed yet, leaves it as is).
        extra_action_maps: more keys laid out like ``mcts_policy``.
        extra_item_lists: more keys laid out like ``lookahead``.

    Example:
        >>> keys = SymmetryKeys(mcts_policy="visits", extra_action_maps=("prior",))
    """

    height_map: NestedKey = "height_map"
    buffer: NestedKey = "buffer"
    lookahead: NestedKey = "lookahead"
    sequence: NestedKey = "sequence"
    action_mask: NestedKey = "action_mask"
    mcts_policy: NestedKey = "mcts_policy"
    action: NestedKey = "action"
    placed_size: NestedKey | None = "placed_size"
    placed_position: NestedKey | None = "placed_position"
    extra_action_maps: tuple[NestedKey, ...] = ()
    extra_item_lists: tuple[NestedKey, ...] = ()

    @property
    def item_lists(self) -> tuple[NestedKey, ...]:
        """Every key holding ``[..., n, 3]`` item sizes (buffer first)."""
        return (self.buffer, self.lookahead, self.sequence, *self.extra_item_lists)

    @property
    def action_maps(self) -> tuple[NestedKey, ...]:
        """Every key laid out like the action mask."""
        return (self.action_mask, self.mcts_policy, *self.extra_action_maps)


DEFAULT_KEYS = SymmetryKeys()


def apply_symmetry(
    td: TensorDictBase,
    g: int | torch.Tensor,
    *,
    bin_size: Sequence[int],
    rotations: int,
    keys: SymmetryKeys = DEFAULT_KEYS,
) -> TensorDictBase:
    """The image of packing data under the bin symmetry ``g``.

    Acts on the root entries of ``td`` named by ``keys`` that are present
    (height map, buffer, lookahead, sequence, action mask, MCTS policy,
    action, and the env's ``placed_size`` / ``placed_position``); every other
    entry is copied (shallow) unchanged, and ``td`` itself is not modified.

    * The height map is rotated / mirrored.
    * Item sizes (buffer, lookahead, sequence, placed size) swap ``w`` and
      ``l`` for odd quarter turns.
    * In the action maps the entry of slot ``s``, orientation ``o`` and FLB
      ``(x, y)`` moves to the FLB of the image of the placed box, in the
      orientation channel of the image item (:func:`orientation_permutation`).
      Positions where the item does not fit the walls are zero / ``False``
      (this includes the cells the FLB shift leaves empty). So a feasible
      action of ``s`` maps to a feasible action of ``g(s)`` and a probability
      target keeps the mass it puts on positions where the item fits.
    * The action becomes the image action; an action whose item does not fit
      the bin at its FLB has no image and becomes ``-1``.
    * Empty slots (zero size) are treated as 1x1 footprints (their map
      entries move cell by cell).

    Index tables are prepared once per ``(W, L, k, device)`` and cached; the
    work is a few gathers over the whole batch (blocked so the index stays in
    cache), with no loop over samples.

    Args:
        td: data with any batch shape ``*B``.
        g: element in ``0..7``, or an integer tensor of shape ``td.batch_size``
            with one element per sample. Within one call all elements must give
            the same output shape (for ``W != L``: all even or all odd ``g``).
        bin_size: ``(W, L, H)`` of the problem ``td`` belongs to.
        rotations: ``k`` in ``{0, 1, 5}``: the action layout has ``k + 1``
            orientation channels.
        keys: entry names (see :class:`SymmetryKeys`).

    Returns:
        A new TensorDict, same batch shape; for odd ``g`` on a rectangular bin
        its maps are ``[L, W]`` (its bin size is
        :func:`transformed_bin_size`).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mask = torch.zeros(1, 1, 3, 3, dtype=torch.bool)
        >>> mask[0, 0, 0, 0] = True  # 2x1 item at FLB (0, 0)
        >>> td = TensorDict(buffer=torch.tensor([[2, 1, 1]]), action_mask=mask.flatten())
        >>> out = apply_symmetry(td, 2, bin_size=(3, 3, 3), rotations=0)
        >>> out["action_mask"].view(3, 3).nonzero().tolist()  # half turn: [1,3)x[2,3)
        [[1, 2]]
    """
    w, l = int(bin_size[0]), int(bin_size[1])
    k1 = len(orientation_table(int(rotations)))
    batch = td.batch_size
    device = td.device
    if device is None:
        present = [td.get(k, None) for k in (keys.height_map, keys.buffer, keys.action_mask)]
        present = [v for v in present if v is not None]
        device = present[0].device if present else torch.device("cpu")
    device = torch.device(device)
    els = Elements(g, batch, device)
    if w != l and els.swap_any != els.swap_all:
        raise ValueError(
            "a rectangular bin cannot mix odd and even quarter turns in one "
            "call (the outputs would have different shapes)"
        )
    wt, lt = (l, w) if els.swap_all else (w, l)
    tab = tables(w, l, int(rotations), device)
    out = td.copy()

    hm = td.get(keys.height_map, None)
    if hm is not None:
        if tuple(hm.shape[-2:]) != (w, l):
            raise ValueError(f"height map of shape {tuple(hm.shape)} does not match bin {w}x{l}")
        lead = lead_dims(hm, 2)
        flat = hm.reshape(-1, w * l)
        gs = els.flat(lead)
        index = tab.cells[els.uniform].expand(flat.shape[0], -1) if gs is None else tab.cells[gs]
        out.set(keys.height_map, torch.gather(flat, 1, index).view(*lead, wt, lt))

    for key in keys.item_lists:
        items = td.get(key, None)
        if items is None:
            continue
        if items.ndim < 2 or items.shape[-1] != 3:
            raise ValueError(f"{key!r} must be [..., n, 3], got {tuple(items.shape)}")
        out.set(key, swap_wl(items, els, lead_dims(items, 2)))

    buffer_src = td.get(keys.buffer, None)
    maps = [(key, td.get(key)) for key in keys.action_maps if key in td.keys(True)]
    if maps:
        if buffer_src is None:
            raise KeyError(f"action maps need the buffer entry {keys.buffer!r}")
        apply_maps(out, maps, els, buffer_src, tab, (w, l, k1), (wt, lt))

    action = td.get(keys.action, None)
    if action is not None:
        if buffer_src is None:
            raise KeyError(f"the action needs the buffer entry {keys.buffer!r}")
        out.set(keys.action, apply_action(action, els, buffer_src, tab, (w, l, k1), (wt, lt)))

    size = td.get(keys.placed_size, None) if keys.placed_size is not None else None
    if size is not None:
        lead = lead_dims(size, 1)
        out.set(keys.placed_size, swap_wl(size, els, lead))
        pos = td.get(keys.placed_position, None) if keys.placed_position is not None else None
        if pos is not None:
            out.set(keys.placed_position, apply_position(pos, size, els, tab, lead))
    return out
