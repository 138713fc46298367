"""Index tables and gathers behind :func:`rlpack.transforms.apply_symmetry`.

For one bin shape ``(W, L)``, orientation count and device, :func:`tables` prepares
once (cached) where every cell and every box corner goes under each of the 8 group
elements. The functions below use them to move whole batches with a few gathers:
:func:`apply_maps` (action masks and MCTS targets, with the front-left-bottom shift
by each item's footprint), :func:`apply_action` and :func:`apply_position`.
:class:`Elements` holds the element(s) of one call: one for the batch or one per sample.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from .group import (
    MIRROR_X,
    NUM_ELEMENTS,
    QUARTER_TURN,
    check_element,
    orientation_permutation,
    orientation_table,
)

def _affine(g: int, w: int, l: int) -> tuple[np.ndarray, np.ndarray]:
    """Forward map ``p'' = A p + t`` of continuous points of a ``w x l`` bin."""
    a = np.eye(2, dtype=np.int64)
    t = np.zeros(2, dtype=np.int64)
    dims = (w, l)
    for _ in range(g % 4):
        a, t = QUARTER_TURN @ a, QUARTER_TURN @ t + np.array([dims[1], 0])
        dims = (dims[1], dims[0])
    if g >= 4:
        a, t = MIRROR_X @ a, MIRROR_X @ t + np.array([dims[0], 0])
    return a, t


def _box_rows(a: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rows ``[c_x, c_y, c_0, c_w, c_l]`` giving a box image's min corner.

    For a box with min corner ``(x, y)`` and extent ``(w, l)``, coordinate
    ``i`` of the image's min corner is ``c_x x + c_y y + c_0 + c_w w + c_l l``.
    """
    rows = np.zeros((2, 5), dtype=np.int64)
    for i in range(2):
        rows[i, 0:2] = a[i]
        rows[i, 2] = t[i]
        rows[i, 3:5] = -(a[i] < 0).astype(np.int64)
    return rows


@dataclasses.dataclass(frozen=True)
class Tables:
    """Index tables of all 8 elements for one ``(W, L, k)`` and device."""

    forward: torch.Tensor  # [8, 2, 5] FLB (source -> target), see _box_rows
    gather: torch.Tensor  # [8, 5] source flat cell of a target FLB, see _tables
    sigma: torch.Tensor  # [8, K] target channel of source channel
    sigma_inv: torch.Tensor  # [8, K] source channel of target channel
    perms: torch.Tensor  # [K, 3]
    cells: torch.Tensor  # [8, W*L] source flat cell of each target flat cell
    rotations: int


@functools.lru_cache(maxsize=64)
def tables(w: int, l: int, rotations: int, device: torch.device) -> Tables:
    """Prepared once per ``(shape, k, device)`` for all elements, then cached."""
    k1 = len(orientation_table(rotations))
    forward = np.zeros((NUM_ELEMENTS, 2, 5), dtype=np.int64)
    gather = np.zeros((5, NUM_ELEMENTS), dtype=np.int64)
    cells = np.zeros((NUM_ELEMENTS, w * l), dtype=np.int64)
    for g in range(NUM_ELEMENTS):
        a, t = _affine(g, w, l)
        forward[g] = _box_rows(a, t)
        # Inverse map in the target frame: p = A^T p'' - A^T t.
        back = _box_rows(a.T, -(a.T @ t))
        # Source flat index src_x * L + src_y of a target FLB with target extent.
        gather[:, g] = back[0] * l + back[1]
        wt, lt = (l, w) if g % 2 else (w, l)
        xx, yy = np.meshgrid(np.arange(wt), np.arange(lt), indexing="ij")
        ones = np.ones_like(xx)
        coords = np.stack([xx, yy, ones, ones, ones])  # unit boxes = cells
        cells[g] = np.tensordot(gather[:, g], coords, axes=1).reshape(-1)
    sigma = np.array(
        [orientation_permutation(g, rotations) for g in range(NUM_ELEMENTS)], dtype=np.int64
    )
    sigma_inv = np.argsort(sigma, axis=1)
    perms = np.array(orientation_table(rotations), dtype=np.int64).reshape(k1, 3)
    as_t = functools.partial(torch.as_tensor, device=device)
    return Tables(
        forward=as_t(forward),
        gather=as_t(np.ascontiguousarray(gather.T)),
        sigma=as_t(sigma),
        sigma_inv=as_t(sigma_inv),
        perms=as_t(perms),
        cells=as_t(cells),
        rotations=rotations,
    )


class Elements:
    """The group element(s) of one call: one for all samples, or one per sample.

    ``uniform`` is the common element (an ``int``) or ``None``; ``per`` is the
    batch-shaped tensor (``None`` when uniform).
    """

    def __init__(self, g: int | torch.Tensor, batch: torch.Size, device: torch.device) -> None:
        self.batch = batch
        self.uniform: int | None = None
        self.per: torch.Tensor | None = None
        if isinstance(g, torch.Tensor) and g.ndim > 0:
            g = g.to(device=device, dtype=torch.long)
            if g.shape != batch:
                raise ValueError(f"g of shape {tuple(g.shape)} must have the batch shape {tuple(batch)}")
            if g.numel() and (int(g.min()) < 0 or int(g.max()) >= NUM_ELEMENTS):
                raise ValueError("group elements must be in 0..7")
            first = g.reshape(-1)[:1]
            if g.numel() == 0 or bool((g == first).all()):
                self.uniform = int(first) if g.numel() else 0
            else:
                self.per = g
        else:
            self.uniform = int(g)
            check_element(self.uniform)
        if self.uniform is not None:
            self.swap_any = self.swap_all = self.uniform % 2 == 1
        else:
            odd = self.per % 2 == 1
            self.swap_any, self.swap_all = bool(odd.any()), bool(odd.all())

    def flat(self, lead: tuple[int, ...]) -> torch.Tensor | None:
        """Per-sample elements broadcast to an entry's leading dims, flattened."""
        if self.per is None:
            return None
        batch = tuple(self.batch)
        if tuple(lead[: len(batch)]) != batch:
            raise ValueError(f"entry with leading dims {lead} does not start with batch {batch}")
        extra = len(lead) - len(batch)
        return self.per.reshape(batch + (1,) * extra).expand(lead).reshape(-1)


def swap_wl(items: torch.Tensor, els: Elements, lead: tuple[int, ...]) -> torch.Tensor:
    """Swap the ``w`` and ``l`` columns of ``items [*lead, n, 3]`` where ``g`` turns."""
    if not els.swap_any:
        return items
    if els.swap_all:
        return items.index_select(-1, _SWAP.to(items.device))
    odd = els.flat(lead) % 2  # per sample: column order (0, 1, 2) or (1, 0, 2)
    perm = _COLUMNS.to(items.device)[odd].view(lead + (1,) * (items.ndim - len(lead) - 1) + (3,))
    return torch.gather(items, -1, perm.expand(items.shape))


_SWAP = torch.tensor([1, 0, 2])
_COLUMNS = torch.tensor([[0, 1, 2], [1, 0, 2]])


def lead_dims(value: torch.Tensor, trailing: int) -> tuple[int, ...]:
    """The leading dims of ``value`` before its last ``trailing`` ones."""
    return tuple(value.shape[: value.ndim - trailing])


def _pick(table: torch.Tensor, els: Elements, gs: torch.Tensor | None) -> torch.Tensor:
    """Rows of a per-element table: ``table[g]`` (uniform) or ``table[gs]``."""
    return table[els.uniform] if gs is None else table[gs]


def apply_position(
    pos: torch.Tensor, size: torch.Tensor, els: Elements, tab: Tables, lead: tuple[int, ...]
) -> torch.Tensor:
    """FLB ``(x, y, z)`` of a placed box of oriented size ``size`` -> its image's FLB."""
    p = pos.reshape(-1, 3).to(torch.long)
    sz = size.reshape(-1, 3).to(torch.long)
    gs = els.flat(lead)
    f = _pick(tab.forward, els, gs)  # [2, 5] or [N, 2, 5]
    ones = torch.ones_like(p[:, 0])
    feats = torch.stack([p[:, 0], p[:, 1], ones, sz[:, 0].clamp_min(1), sz[:, 1].clamp_min(1)], 1)
    xy = (f * feats[:, None, :]).sum(-1)
    new = torch.cat([xy, p[:, 2:]], dim=1)
    placed = sz.ne(0).any(-1, keepdim=True)
    return torch.where(placed, new, p).to(pos.dtype).reshape(pos.shape)


_ROW_TABLE_LIMIT = 1 << 22
"""Largest row table (entries) built; bigger bins use the arithmetic index."""


def _row_table_entries(w: int, l: int, k1: int) -> int:
    m = max(w, l) + 2
    return NUM_ELEMENTS * k1 * m * m * w * l


@functools.lru_cache(maxsize=16)
def _row_table(w: int, l: int, rotations: int, device: torch.device) -> torch.Tensor:
    """Gather rows for every (element, target channel, target footprint).

    Row ``((g*K + o'')*M + fw)*M + fl`` (``M = max(W, L) + 2``; footprints
    clamped to ``1..M-1``) lists, for each target cell ``(x'', y'')`` taken as
    the FLB of a ``fw x fl`` box in channel ``o''`` of the image under ``g``,
    the source index ``o*W*L + x*L + y`` within one buffer slot, or the
    sentinel ``K*W*L`` (a zero pad) where the box does not fit the walls.
    """
    k1 = len(orientation_table(rotations))
    m = max(w, l) + 2
    tab = tables(w, l, rotations, torch.device("cpu"))
    coef = tab.gather.numpy()  # [8, 5]
    sigma_inv = tab.sigma_inv.numpy()
    rows = np.full((NUM_ELEMENTS, k1, m, m, w * l), k1 * w * l, dtype=np.int64)
    fw = np.maximum(np.arange(m), 1)[:, None, None, None]
    fl = np.maximum(np.arange(m), 1)[None, :, None, None]
    for g in range(NUM_ELEMENTS):
        wt, lt = (l, w) if g % 2 else (w, l)
        xx = np.arange(wt)[None, None, :, None]
        yy = np.arange(lt)[None, None, None, :]
        cx, cy, c0, cw, cl = coef[g]
        src = cx * xx + cy * yy + c0 + cw * fw + cl * fl  # [m, m, W'', L'']
        fits = (xx + fw <= wt) & (yy + fl <= lt)
        for o in range(k1):
            val = np.where(fits, src + sigma_inv[g, o] * w * l, k1 * w * l)
            rows[g, o] = val.reshape(m, m, wt * lt)
    return torch.as_tensor(rows.reshape(-1, w * l), device=device)


def _target_oriented(
    buf: torch.Tensor, els: Elements, tab: Tables, lead: tuple[int, ...]
) -> torch.Tensor:
    """Oriented sizes ``[N, b, K, 3]`` of the image items (target channels)."""
    n, nb = buf.shape[:2]
    target = swap_wl(buf.reshape(lead + (nb, 3)), els, lead).reshape(n, nb, 3)
    k1 = tab.perms.shape[0]
    return target.index_select(-1, tab.perms.reshape(-1)).view(n, nb, k1, 3)


def _map_rows(
    els: Elements, buffer_src: torch.Tensor, tab: Tables, src_shape: tuple[int, int, int]
) -> torch.Tensor:
    """Row ids ``[N, b, K]`` into :func:`_row_table` for every (sample, slot, channel)."""
    w, l, k1 = src_shape
    nb = buffer_src.shape[-2]
    lead = lead_dims(buffer_src, 2)
    buf = buffer_src.reshape(-1, nb, 3).to(torch.long)
    m = max(w, l) + 2
    oriented = _target_oriented(buf, els, tab, lead)
    fw = oriented[..., 0].clamp(0, m - 1)
    fl = oriented[..., 1].clamp(0, m - 1)
    channel = torch.arange(k1, device=buf.device)
    gs = els.flat(lead)
    g_part = els.uniform * k1 if gs is None else (gs * k1)[:, None, None]
    return ((g_part + channel) * m + fw) * m + fl


_CHUNK_ENTRIES = 1 << 17
"""Target size (entries) of one gather chunk: its index stays in cache."""


def _map_index_arithmetic(
    els: Elements,
    buffer_src: torch.Tensor,
    tab: Tables,
    src_shape: tuple[int, int, int],
    dst_shape: tuple[int, int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather index and vacated-cell mask for action maps, ``[N, b, K*W''*L'']``.

    Fallback for bins too large for :func:`_row_table`: builds the index from
    per-axis parts (an outer sum), then masks.

    Target entry ``(n, s, o'', x'', y'')`` reads source entry
    ``(n, s, sigma^-1(o''), src(x'', y''))`` where ``src`` is the FLB of the
    preimage of the target box; where the target box does not fit the walls
    the index is clamped to a fitting position and the entry is masked.
    """
    w, l, k1 = src_shape
    wt, lt = dst_shape
    nb = buffer_src.shape[-2]
    lead = lead_dims(buffer_src, 2)
    gs = els.flat(lead)
    buf = buffer_src.reshape(-1, nb, 3).to(torch.long)
    n = buf.shape[0]
    # Target footprint in target channel o'': the oriented size of the image item.
    oriented = _target_oriented(buf, els, tab, lead)  # [N, b, K, 3]
    ext_w = oriented[..., 0].clamp_min(1)
    ext_l = oriented[..., 1].clamp_min(1)
    xs = torch.arange(wt, device=buf.device)
    ys = torch.arange(lt, device=buf.device)
    # Where the target box does not fit: x'' + w'' > W'' or y'' + l'' > L''.
    bad_x = xs > (wt - ext_w)[..., None]  # [N, b, K, W'']
    bad_y = ys > (lt - ext_l)[..., None]  # [N, b, K, L'']
    # Indices are computed at a clamped, fitting target box.
    cw, cl = ext_w.clamp_max(wt), ext_l.clamp_max(lt)
    xc = torch.minimum(xs, (wt - cw)[..., None])
    yc = torch.minimum(ys, (lt - cl)[..., None])
    cells = w * l
    c = _pick(tab.gather, els, gs)  # [5] or [N, 5]: coef_x, coef_y, base, coef_w, coef_l
    src_o = _pick(tab.sigma_inv, els, gs)  # [K] or [N, K]
    if gs is None:
        cx, cy, c0, cwc, clc = (int(v) for v in c.tolist())
        const = src_o * cells + c0 + cwc * cw + clc * cl  # [N, b, K]
        u = const[..., None] + cx * xc
        v = cy * yc
    else:
        const = src_o[:, None, :] * cells + c[:, 2, None, None] + c[:, 3, None, None] * cw
        const = const + c[:, 4, None, None] * cl
        u = const[..., None] + c[:, 0, None, None, None] * xc
        v = c[:, 1, None, None, None] * yc
    index = (u[..., :, None] + v[..., None, :]).view(n, nb, k1 * wt * lt)
    vacated = (bad_x[..., :, None] | bad_y[..., None, :]).view(n, nb, k1 * wt * lt)
    return index, vacated


def apply_maps(
    out: TensorDictBase,
    maps: list[tuple[NestedKey, torch.Tensor]],
    els: Elements,
    buffer_src: torch.Tensor,
    tab: Tables,
    src_shape: tuple[int, int, int],
    dst_shape: tuple[int, int],
) -> None:
    """Writes the images of the action maps ``maps`` into ``out``."""
    w, l, k1 = src_shape
    wt, lt = dst_shape
    nb = buffer_src.shape[-2]
    buf_lead = lead_dims(buffer_src, 2)
    size = nb * k1 * w * l
    checked = []
    for key, value in maps:
        if value.ndim >= 4 and tuple(value.shape[-4:]) == (nb, k1, w, l):
            lead, unflat = lead_dims(value, 4), True
        elif value.ndim >= 1 and value.shape[-1] == size:
            lead, unflat = lead_dims(value, 1), False
        else:
            raise ValueError(
                f"{key!r} of shape {tuple(value.shape)} does not match the action "
                f"layout b*(k+1)*W*L = {nb}*{k1}*{w}*{l}"
            )
        if lead != buf_lead:
            raise ValueError(f"{key!r} leading dims {lead} differ from the buffer's {buf_lead}")
        shape = (*lead, nb, k1, wt, lt) if unflat else (*lead, size)
        checked.append((key, value.reshape(-1, nb, size // nb), shape))
    n = checked[0][1].shape[0]
    per = size // nb  # entries per slot (same before and after)

    if _row_table_entries(w, l, k1) > _ROW_TABLE_LIMIT:
        index, vacated = _map_index_arithmetic(els, buffer_src, tab, src_shape, dst_shape)
        for key, flat, shape in checked:
            new = torch.gather(flat, 2, index)
            new.masked_fill_(vacated, 0)
            out.set(key, new.view(shape))
        return

    # Row-table path, blocked over samples so the index and the padded source
    # stay in cache; buffers are reused across blocks.
    rows = _row_table(w, l, tab.rotations, _first_device(checked))
    row_ids = _map_rows(els, buffer_src, tab, src_shape).view(n, nb * k1)
    chunk = max(1, min(n, _CHUNK_ENTRIES // max(1, size)))
    results = [torch.empty((n, nb, per), dtype=f.dtype, device=f.device) for _, f, _ in checked]
    index = torch.empty((chunk * nb * k1, wt * lt), dtype=torch.long, device=rows.device)
    pads = [f.new_zeros((chunk, nb, per + 1)) for _, f, _ in checked]
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        c = stop - start
        idx = index[: c * nb * k1]
        torch.index_select(rows, 0, row_ids[start:stop].reshape(-1), out=idx)
        idx = idx.view(c, nb, per)
        for (_, flat, _), pad, res in zip(checked, pads, results):
            src = pad[:c]
            src[..., :per].copy_(flat[start:stop])  # the last entry stays the zero pad
            torch.gather(src, 2, idx, out=res[start:stop])
    for (key, _, shape), res in zip(checked, results):
        out.set(key, res.view(shape))


def _first_device(checked: list) -> torch.device:
    return checked[0][1].device


def apply_action(
    action: torch.Tensor,
    els: Elements,
    buffer_src: torch.Tensor,
    tab: Tables,
    src_shape: tuple[int, int, int],
    dst_shape: tuple[int, int],
) -> torch.Tensor:
    """Image of flat actions; ``-1`` where the item does not fit at the FLB."""
    w, l, k1 = src_shape
    wt, lt = dst_shape
    nb = buffer_src.shape[-2]
    lead = lead_dims(buffer_src, 2)
    gs = els.flat(lead)
    buf = buffer_src.reshape(-1, nb, 3).to(torch.long)
    if action.numel() != buf.shape[0]:
        raise ValueError(
            f"action of shape {tuple(action.shape)} needs one entry per buffer "
            f"(leading dims {lead})"
        )
    a = action.reshape(-1).to(torch.long)
    total = nb * k1 * w * l
    ok = (a >= 0) & (a < total)
    a_c = a.clamp(0, total - 1)
    y = a_c % l
    x = (a_c // l) % w
    o = (a_c // (w * l)) % k1
    slot = a_c // (w * l * k1)
    item = buf.gather(1, slot[:, None, None].expand(-1, 1, 3))[:, 0]  # [N, 3]
    oriented = item.gather(1, tab.perms[o])
    ew = oriented[:, 0].clamp_min(1)
    el = oriented[:, 1].clamp_min(1)
    ok &= (x + ew <= w) & (y + el <= l)
    f = _pick(tab.forward, els, gs)  # [2, 5] or [N, 2, 5]
    feats = torch.stack([x, y, torch.ones_like(x), ew, el], dim=1)  # [N, 5]
    xy = (f * feats[:, None, :]).sum(-1)  # [N, 2]
    o_new = _pick(tab.sigma, els, gs)
    o_new = o_new[o] if gs is None else o_new.gather(1, o[:, None])[:, 0]
    new = ((slot * k1 + o_new) * wt + xy[:, 0]) * lt + xy[:, 1]
    new = torch.where(ok, new, torch.full_like(new, -1)).to(action.dtype)
    return new.reshape(action.shape)

