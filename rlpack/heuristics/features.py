"""What every heuristic ranks on: per-candidate placement features and the lexicographic argmin.

:class:`PlacementFeatures` computes, lazily and for the whole batch at once, the
quantities the rules compare (rest height, trapped gap, contact, flushness, pivot
classes, margins, ...) for every candidate ``(slot, orientation, x, y)``;
:func:`lexicographic_argmin` picks the best feasible candidate under a list of keys.
Contact and flushness use a compiled (numba) kernel on CPU and torch elsewhere.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import torch
from torch import Tensor

from rlpack.envs import core

try:  # numba is a dependency, but keep the torch path working without it
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

__all__ = ["PlacementFeatures", "lexicographic_argmin"]


# ----------------------------------------------------------------------------- ranking
def lexicographic_argmin(keys: Sequence[Tensor], mask: Tensor) -> Tensor:
    """Per row, the flat index of the masked candidate that is smallest in ``keys`` order.

    Candidates are compared on ``keys[0]``; ties on ``keys[1]``; and so on. A tie left
    after the last key goes to the lowest flat index. Rows without any candidate get 0.

    Args:
        keys: tensors broadcastable to ``mask``'s shape ``[N, ...]``; lower is better.
        mask: ``[N, ...]`` bool, the candidates allowed.

    Returns:
        ``[N]`` int64 flat indices into ``mask[n].flatten()``.

    Examples:
        >>> mask = torch.tensor([[True, True, True, False]])
        >>> lexicographic_argmin([torch.tensor([[1, 0, 0, -9]]), torch.tensor([[0, 5, 3, 0]])], mask)
        tensor([2])
    """
    alive = mask.flatten(1)
    for key in keys:
        value = torch.broadcast_to(key, mask.shape).flatten(1).double()
        value = value.masked_fill(~alive, float("inf"))
        best = value.min(dim=1, keepdim=True).values
        alive = alive & (value == best)
    return alive.to(torch.uint8).argmax(dim=1)  # first True; 0 when the row has none


# ---------------------------------------------------------------------------- features
class PlacementFeatures:
    """Lazily computed per-candidate quantities, each broadcastable to ``[N, M, W, L]``.

    ``M = b * (k+1)`` candidate sizes: buffer slot ``s``, orientation ``o`` is
    candidate ``s * (k+1) + o``, the same layout as the flat action. Values at
    candidates that do not fit are meaningless (the action mask removes them).

    Args:
        height_map: ``[N, W, L]`` int64.
        buffer: ``[N, b, 3]`` int64 item sizes (zeros = empty slot).
        height: bin height ``H``.
        rotations: ``k`` (see :data:`rlpack.envs.core.ORIENTATIONS`).
        backend: backend of :func:`rlpack.envs.core.placement_stats`.

    Examples:
        >>> f = PlacementFeatures(torch.zeros(1, 4, 4, dtype=torch.long),
        ...                       torch.tensor([[[2, 2, 1]]]), height=4)
        >>> f.contact[0, 0, 0, 0].item()  # floor 4 cells + two walls of 2x1 each
        8
    """

    def __init__(self, height_map: Tensor, buffer: Tensor, height: int, rotations: int = 0,
                 backend: str = "auto"):
        self.height_map = height_map.long()
        self.height = int(height)
        self.rotations = int(rotations)
        self.num_orientations = core.check_rotations(self.rotations)
        self.sizes = core.orient(buffer.long(), self.rotations).flatten(1, 2)  # [N, M, 3]
        self.backend = backend
        N, W, L = self.height_map.shape
        self.W, self.L = W, L
        dev = self.height_map.device
        self.x = torch.arange(W, device=dev)[:, None]  # [W, 1]
        self.y = torch.arange(L, device=dev)  # [L]
        size = self.sizes[..., None, None, :]  # [N, M, 1, 1, 3]
        self.w, self.l, self.h = size[..., 0], size[..., 1], size[..., 2]
        M = self.sizes.shape[1]
        cand = torch.arange(M, device=dev)[:, None, None]  # [M, 1, 1]
        self.slot = cand // self.num_orientations
        self.orientation = cand % self.num_orientations

    # stats from the env core -----------------------------------------------------
    @cached_property
    def stats(self) -> core.PlacementStats:
        """:class:`rlpack.envs.core.PlacementStats` of every candidate."""
        return core.placement_stats(self.height_map, self.sizes, self.height, self.backend)

    @property
    def z(self) -> Tensor:
        """Rest height of the item's bottom."""
        return self.stats.rest_height

    @cached_property
    def area(self) -> Tensor:
        """Footprint cells ``w * l``."""
        return self.w * self.l

    @cached_property
    def volume(self) -> Tensor:
        """Item volume ``w * l * h``."""
        return self.area * self.h

    @cached_property
    def top(self) -> Tensor:
        """Height of the item's top face, ``z + h``."""
        return self.z + self.h

    # height-map sums ----------------------------------------------------------------
    @cached_property
    def footprint_sum(self) -> Tensor:
        """Sum of the height map over the footprint (via a 2D prefix sum)."""
        N, W, L = self.height_map.shape
        prefix = torch.nn.functional.pad(self.height_map.cumsum(1).cumsum(2), (1, 0, 1, 0))
        flat = prefix.flatten(1)  # [N, (W+1)*(L+1)]
        x0, y0 = self.x, self.y
        x1 = (x0 + self.w).clamp(max=W)
        y1 = (y0 + self.l).clamp(max=L)
        shape = torch.broadcast_shapes(x1.shape, y1.shape)

        def corner(xs: Tensor, ys: Tensor) -> Tensor:
            idx = torch.broadcast_to(xs * (L + 1) + ys, shape).reshape(N, -1)
            return flat.gather(1, idx).reshape(shape)

        return corner(x1, y1) - corner(x0, y1) - corner(x1, y0) + corner(x0, y0)

    @cached_property
    def gap(self) -> Tensor:
        """Empty cells trapped under the item: ``w * l * z - footprint_sum``."""
        return self.area * self.z - self.footprint_sum

    @cached_property
    def growth(self) -> Tensor:
        """Growth of the height map's sum: ``w * l * (z + h) - footprint_sum``."""
        return self.area * self.top - self.footprint_sum

    # contacts -----------------------------------------------------------------------
    def _strip(self, axis: int, far: bool) -> Tensor:
        """Heights of the cells just outside one side face, ``[N, M, W, L, J]``.

        ``axis`` 0 = the x faces (cells at ``x - 1`` or ``x + w``, running along y),
        1 = the y faces. Walls read as the bin height; ``J`` = the longest side, cells
        past the face's length read as -1 (no contact).
        """
        N, W, L = self.height_map.shape
        H = self.height
        padded = torch.nn.functional.pad(self.height_map, (1, 1, 1, 1), value=H)  # [N, W+2, L+2]
        flat = padded.flatten(1)
        J = max(int(self.sizes[..., :2].max()), 1)
        j = torch.arange(J, device=padded.device)
        x, y = self.x[..., None], self.y[:, None]  # [W, 1, 1], [L, 1]
        w, l = self.w[..., None], self.l[..., None]  # [N, M, 1, 1, 1]
        if axis == 0:
            px = (x + w + 1) if far else (x + 0 * w)
            py = y + 1 + j + 0 * w
            length = l
        else:
            px = x + 1 + j + 0 * w
            py = (y + l + 1) if far else (y + 0 * l)
            length = w
        px = px.clamp(0, W + 1)
        py = py.clamp(0, L + 1)
        shape = torch.broadcast_shapes(px.shape, py.shape, (N, 1, W, L, J))
        idx = torch.broadcast_to(px * (L + 2) + py, shape).reshape(N, -1)
        cells = flat.gather(1, idx).reshape(shape)
        return torch.where(j < length, cells, -1)

    @cached_property
    def strips(self) -> list[Tensor]:
        """Heights just outside the four side faces (-x, +x, -y, +y), see :meth:`_strip`."""
        return [self._strip(axis, far) for axis in (0, 1) for far in (False, True)]

    @cached_property
    def _sides(self) -> tuple[Tensor, Tensor]:
        """``(side_contact, flush)``: compiled on CPU when numba is there, else from :attr:`strips`."""
        backend = self.backend
        if backend == "auto":
            cpu = self.height_map.device.type == "cpu"
            backend = "numba" if (cpu and _sides_kernel is not None) else "torch"
        if backend == "numba":
            N, M = self.sizes.shape[:2]
            contact = torch.empty((N, M, self.W, self.L), dtype=torch.long)
            flush = torch.empty((N, M, self.W, self.L), dtype=torch.long)
            _sides_kernel(self.height_map.contiguous().numpy(), self.sizes.contiguous().numpy(),
                          self.z.contiguous().numpy(), self.height, contact.numpy(), flush.numpy())
            return contact, flush
        z, top = self.z[..., None], self.top[..., None]
        contact = sum((torch.minimum(cells, top) - z).clamp(min=0).sum(-1) for cells in self.strips)
        flush = sum((cells == top).sum(-1) for cells in self.strips)
        return contact, flush

    @property
    def side_contact(self) -> Tensor:
        """Area of the item's four side faces touching walls or packed boxes."""
        return self._sides[0]

    @property
    def flush(self) -> Tensor:
        """Neighbouring cells (walls included) whose height equals the item's top."""
        return self._sides[1]

    @cached_property
    def contact(self) -> Tensor:
        """Bottom support cells plus :attr:`side_contact` (the 3D touching area)."""
        return self.stats.supported + self.side_contact

    # height-map corners ------------------------------------------------------------
    @cached_property
    def corner_group(self) -> Tensor:
        """Pivot-point class of each position (0, 1, 2), or 3 when it is not a pivot.

        Dube & Kanavathy's pivots of a packed box at ``(xi, yi, zi)`` of size
        ``(wi, li, hi)`` are ``(xi + wi, yi, zi)`` (beside it along x), ``(xi, yi, zi + hi)``
        (on top) and ``(xi, yi + li, zi)`` (beside it along y). On a height map, with the
        item's FLB cell at its rest height ``z``, these read:

        * class 0, beside along x: the ``-x`` neighbour is higher (a box or the wall) and
          its front edge is level with the item's (``y == 0`` or the ``-x, -y`` cell
          differs); the floor's corner ``(0, 0)`` is in this class;
        * class 1, on top: the FLB cell is a corner of a flat region (its ``-x`` and
          ``-y`` neighbours are at other heights);
        * class 2, beside along y: as class 0 with x and y swapped.
        """
        hm = self.height_map[:, None]  # [N, 1, W, L]
        wall = self.height + 1
        left = torch.nn.functional.pad(hm, (0, 0, 1, 0), value=wall)[:, :, :-1]  # hm[x-1, y]
        front = torch.nn.functional.pad(hm, (1, 0), value=wall)[..., :-1]  # hm[x, y-1]
        corner = torch.nn.functional.pad(hm, (1, 0, 1, 0), value=wall)[:, :, :-1, :-1]
        z = self.z
        on = hm == z
        beside_x = on & (left > z) & ((self.y == 0) | (corner != left))
        on_top = on & (left != z) & (front != z)
        beside_y = on & (front > z) & ((self.x == 0) | (corner != front))
        return torch.where(beside_x, 0, torch.where(on_top, 1, torch.where(beside_y, 2, 3)))

    @cached_property
    def is_pivot(self) -> Tensor:
        """Whether the position is a pivot point (see :attr:`corner_group`)."""
        return self.corner_group < 3

    # free margins -------------------------------------------------------------------
    def _line_max(self, axis: int) -> Tensor:
        """Max height of a line of cells as long as the item's far face, at every offset.

        Returns ``[N, M, W, L]``: entry ``[.., i, j]`` is the max height of the cells
        ``(i, j .. j + l - 1)`` (axis 0) or ``(i .. i + w - 1, j)`` (axis 1); the rest
        height of a 1-wide (or 1-long) box there.
        """
        one = torch.ones_like(self.sizes[..., 0])
        if axis == 0:
            line = torch.stack([one, self.sizes[..., 1], one], -1)
        else:
            line = torch.stack([self.sizes[..., 0], one, one], -1)
        return core.placement_stats(self.height_map, line, self.height, self.backend).rest_height

    def _run(self, axis: int) -> Tensor:
        """Free cells beyond the item's far face along ``axis`` at its rest height.

        Counts consecutive lines of cells past the face whose heights are all ``<= z``
        (stops at a wall or at a taller cell): how much room the item leaves that way.
        """
        lines = self._line_max(axis)
        W, L = self.W, self.L
        z = self.z
        run = torch.zeros_like(z)
        free = torch.ones_like(z, dtype=torch.bool)
        for d in range(W if axis == 0 else L):
            if axis == 0:
                xi, yi = self.x + self.w + d, self.y + 0 * self.w
                inside = xi < W
            else:
                xi, yi = self.x + 0 * self.l, self.y + self.l + d
                inside = yi < L
            shape = torch.broadcast_shapes(xi.shape, yi.shape)
            idx = torch.broadcast_to(xi.clamp(max=W - 1) * L + yi.clamp(max=L - 1), shape)
            cells = lines.flatten(2).gather(2, idx.flatten(2)).reshape(shape)
            free = free & inside & (cells <= z)
            if not bool(free.any()):
                break
            run = run + free.long()
        return run

    @cached_property
    def margins(self) -> Tensor:
        """Room left around the item in its empty space: free run in +x, in +y, and above."""
        return self._run(0) + self._run(1) + (self.height - self.top)


# ------------------------------------------------------------------- compiled sides
def _sides_loop(hm, sizes, rest, height, contact, flush):  # pragma: no cover - jitted
    """Compiled :attr:`PlacementFeatures._sides`: walls read as ``height``."""
    N, W, L = hm.shape
    M = sizes.shape[1]
    for n in _prange(N):
        for m in range(M):
            w = sizes[n, m, 0]
            l = sizes[n, m, 1]
            h = sizes[n, m, 2]
            for x in range(W):
                for y in range(L):
                    c = 0
                    f = 0
                    if w > 0 and l > 0 and x + w <= W and y + l <= L:
                        z = rest[n, m, x, y]
                        top = z + h
                        for j in range(y, y + l):  # the two x faces
                            for i in (x - 1, x + w):
                                v = height if (i < 0 or i >= W) else hm[n, i, j]
                                c += max(min(v, top) - z, 0)
                                f += v == top
                        for i in range(x, x + w):  # the two y faces
                            for j in (y - 1, y + l):
                                v = height if (j < 0 or j >= L) else hm[n, i, j]
                                c += max(min(v, top) - z, 0)
                                f += v == top
                    contact[n, m, x, y] = c
                    flush[n, m, x, y] = f


if _numba is not None:
    _prange = _numba.prange
    _sides_kernel = _numba.njit(cache=True, nogil=True)(_sides_loop)
else:  # pragma: no cover
    _prange = range
    _sides_kernel = None
