"""TorchRL replay-buffer transforms for bin-symmetry data augmentation.

Two ways to use the symmetry group (see :mod:`rlpack.transforms.symmetry`):

* :class:`SymmetryExpand`, a *write-time* transform: ``rb.extend(td)`` stores
  every sample together with its images (8 for square bins, 4 for rectangular
  ones), so a prioritized buffer keeps one priority per image.
* :class:`RandomSymmetry`, a *sample-time* transform: each sampled element
  gets one random group element; the batch shape is kept, so the ``index``
  and ``priority_weight`` entries that
  :class:`~torchrl.data.TensorDictPrioritizedReplayBuffer` adds to a sample
  still describe the stored items.

Both rely only on the documented TensorDict entries (``height_map``,
``buffer``, ``lookahead``, ``sequence``, ``action_mask``, ``mcts_policy``,
``action``; names configurable with :class:`SymmetryKeys`), never on the env.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
    >>> from rlpack.transforms import SymmetryExpand
    >>> rb = TensorDictPrioritizedReplayBuffer(
    ...     alpha=0.6, beta=0.4, storage=LazyTensorStorage(100), priority_key="td_error")
    >>> rb.append_transform(SymmetryExpand(bin_size=(4, 4, 4), rotations=1))  # doctest: +ELLIPSIS
    TensorDictPrioritizedReplayBuffer(...)
    >>> td = TensorDict(
    ...     height_map=torch.zeros(2, 4, 4, dtype=torch.long),
    ...     buffer=torch.tensor([[[2, 1, 1]], [[1, 1, 3]]]),
    ...     td_error=torch.ones(2), batch_size=[2])
    >>> _ = rb.extend(td)
    >>> len(rb)
    16
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from .group import NUM_ELEMENTS, allowed_elements, swaps_axes
from .symmetry import DEFAULT_KEYS, SymmetryKeys, apply_symmetry

__all__ = ["SymmetryExpand", "RandomSymmetry"]


class _SymmetryBase(Transform):
    def __init__(
        self,
        bin_size: Sequence[int],
        rotations: int,
        *,
        elements: Sequence[int] | None = None,
        allow_shape_change: bool = False,
        keys: SymmetryKeys = DEFAULT_KEYS,
        next_key: NestedKey | None = "next",
        element_key: NestedKey | None = None,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.bin_size = tuple(int(s) for s in bin_size)
        self.rotations = int(rotations)
        if elements is None:
            elements = allowed_elements(self.bin_size, allow_shape_change)
        elements = tuple(int(g) for g in elements)
        if not elements or any(not 0 <= g < NUM_ELEMENTS for g in elements):
            raise ValueError(f"elements must be a non-empty subset of 0..7, got {elements}")
        if len(set(elements)) != len(elements):
            raise ValueError(f"elements repeat: {elements}")
        self.elements = elements
        self.keys = keys
        self.next_key = next_key
        self.element_key = element_key

    @property
    def _square(self) -> bool:
        return self.bin_size[0] == self.bin_size[1]

    def _apply(self, td: TensorDictBase, g: torch.Tensor) -> TensorDictBase:
        out = apply_symmetry(td, g, bin_size=self.bin_size, rotations=self.rotations, keys=self.keys)
        if self.next_key is not None:
            nxt = td.get(self.next_key, None)
            if isinstance(nxt, TensorDictBase):
                g_next = g.reshape(tuple(g.shape) + (1,) * (nxt.batch_dims - g.ndim))
                g_next = g_next.expand(nxt.batch_size)
                out.set(
                    self.next_key,
                    apply_symmetry(
                        nxt, g_next, bin_size=self.bin_size, rotations=self.rotations, keys=self.keys
                    ),
                )
        if self.element_key is not None:
            out.set(self.element_key, g.clone())
        return out

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(bin_size={self.bin_size}, rotations={self.rotations}, "
            f"elements={self.elements})"
        )


class SymmetryExpand(_SymmetryBase):
    """Write-time augmentation: each sample becomes its images under the group.

    Used as a replay-buffer transform, ``rb.extend(td)`` (``td`` with batch
    shape ``[N, ...]``) stores ``N * len(elements)`` items: sample ``n``'s
    image under ``elements[j]`` at position ``n * len(elements) + j`` of the
    extended batch. Every other entry (priority, reward, value target, ...) is
    repeated, so a prioritized buffer starts each image with the sample's
    priority and updates them separately afterwards. Sampling is untouched.

    The expansion runs in :meth:`_inv_call`, the hook
    ``ReplayBuffer.extend`` reaches through ``Transform.inv``; :meth:`forward`
    (run by ``ReplayBuffer.sample``) is the identity. Write with ``extend``
    (a batch, even of one sample), not ``add``, which stores a single item.

    Args:
        bin_size: ``(W, L, H)`` of the stored data.
        rotations: ``k`` (0, 1 or 5) of the action layout.
        elements: group elements to store, in order. Defaults to
            :func:`allowed_elements` (all 8 for square bins, ``(0, 2, 4, 6)``
            for rectangular ones). The identity need not be included.
        allow_shape_change: accepted for symmetry with :class:`RandomSymmetry`;
            a rectangular bin's odd quarter turns change the map shape and
            cannot share one storage with the others, so they raise.
        keys: entry names (:class:`SymmetryKeys`).
        next_key: a sub-TensorDict (e.g. ``"next"``) transformed with the same
            element when present; ``None`` leaves it alone.
        element_key: if set, the element used for each image is written there
            (``int64``, batch shaped).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = SymmetryExpand(bin_size=(3, 3, 3), rotations=0)
        >>> td = TensorDict(height_map=torch.zeros(5, 3, 3, dtype=torch.long), batch_size=[5])
        >>> t.inv(td).batch_size
        torch.Size([40])
    """

    def __init__(self, bin_size: Sequence[int], rotations: int, **kwargs) -> None:
        super().__init__(bin_size, rotations, **kwargs)
        if not self._square and any(swaps_axes(g) for g in self.elements):
            raise ValueError(
                "odd quarter turns of a rectangular bin change the map shape "
                "[W, L] -> [L, W]; one storage cannot hold both. Use the even "
                "elements here, or RandomSymmetry(allow_shape_change=True)."
            )

    def expand(self, td: TensorDictBase) -> TensorDictBase:
        """The ``len(elements)`` images of each sample along the first batch dim.

        A TensorDict with empty batch shape gives a batch of ``len(elements)``.
        """
        if td.batch_dims and td.batch_size[0] == 0:  # nothing written: nothing to expand
            return td.clone()
        images = []
        for g in self.elements:  # a handful of whole-batch calls, one per element
            g_t = torch.full(td.batch_size, g, dtype=torch.long, device=td.device)
            images.append(self._apply(td, g_t))
        if td.batch_dims == 0:
            return torch.stack(images, dim=0)
        return torch.stack(images, dim=1).reshape(-1, *td.batch_size[1:])

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.expand(tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict


class RandomSymmetry(_SymmetryBase):
    """Sample-time augmentation: one random group element per sampled item.

    Keeps the batch shape, so ``index`` and ``priority_weight`` written by a
    prioritized TensorDict replay buffer after the transform still refer to
    the stored items (expanding at sampling time would break them).

    For a rectangular bin with ``allow_shape_change=True`` the shapes
    ``[W, L]`` and ``[L, W]`` cannot share a batch: each call first draws one
    class (even or odd quarter turns, weighted by their counts in
    ``elements``), then a per-sample element within it, so each sample's
    element is still uniform over ``elements``.

    Args:
        bin_size: ``(W, L, H)`` of the stored data.
        rotations: ``k`` (0, 1 or 5) of the action layout.
        elements: elements drawn uniformly; defaults to :func:`allowed_elements`.
        allow_shape_change: allow odd quarter turns of a rectangular bin.
        generator: a ``torch.Generator`` (CPU) for the draws.
        seed: convenience: seeds a fresh generator (ignored with ``generator``).
        keys: entry names (:class:`SymmetryKeys`).
        next_key: sub-TensorDict transformed with the same element when present.
        element_key: if set, the drawn element of each sample is written there.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = RandomSymmetry(bin_size=(3, 3, 3), rotations=0, seed=0, element_key="g")
        >>> td = TensorDict(height_map=torch.zeros(5, 3, 3, dtype=torch.long), batch_size=[5])
        >>> out = t(td)
        >>> out.batch_size, out["g"].shape
        (torch.Size([5]), torch.Size([5]))
    """

    def __init__(
        self,
        bin_size: Sequence[int],
        rotations: int,
        *,
        generator: torch.Generator | None = None,
        seed: int | None = None,
        **kwargs,
    ) -> None:
        super().__init__(bin_size, rotations, **kwargs)
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator

    def draw(self, batch_size: torch.Size) -> torch.Tensor:
        """Random elements, one per sample, shaped ``batch_size`` (on CPU)."""
        els = torch.as_tensor(self.elements, dtype=torch.long)
        if not self._square:
            odd = els % 2 == 1
            if bool(odd.any()) and bool((~odd).any()):
                pick_odd = bool(
                    torch.rand((), generator=self.generator) < odd.float().mean()
                )
                els = els[odd == pick_odd]
        which = torch.randint(len(els), tuple(batch_size), generator=self.generator)
        return els[which]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        g = self.draw(tensordict.batch_size)
        if tensordict.device is not None:
            g = g.to(tensordict.device)
        return self._apply(tensordict, g)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(next_tensordict)
