"""Rules from the literature (and the random baseline), each a short list of ranking keys.

``random``, ``first-fit``, ``dube2006`` (Dube & Kanavathy 2006), ``heightmap-min``
(Wang & Hauser 2019), ``boundary-rule`` (Zhao et al. 2021) and ``onlinebph`` (Ha et
al. 2017), read for an online robot with a buffer and a height map.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rlpack.envs.rules import SupportRule
from rlpack.heuristics.base import Heuristic
from rlpack.heuristics.features import PlacementFeatures

__all__ = ["BoundaryRule", "Dube2006", "FirstFit", "HeightmapMin", "OnlineBPH", "RandomFeasible"]


class RandomFeasible(Heuristic):
    """``random``: a uniformly random feasible action (own seeded generator).

    Args:
        seed: seed of the policy's ``torch.Generator``.
    """

    name = "random"

    def __init__(self, bin_size: Sequence[int] = (10, 10, 10), rotations: int = 0,
                 backend: str = "auto", rules: str | SupportRule = "paper", seed: int = 0):
        super().__init__(bin_size, rotations, backend, rules)
        self.seed = int(seed)
        self.generator = torch.Generator()
        self.generator.manual_seed(self.seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("action_mask")
        weights = mask.double().cpu()
        weights[~mask.any(-1).cpu()] = 1.0
        action = torch.multinomial(weights, 1, generator=self.generator).squeeze(-1)
        tensordict.set("action", action.to(mask.device))
        return tensordict


class FirstFit(Heuristic):
    """``first-fit``: deepest-bottom-left fill, the lowest rest height, then lowest x, then y.

    Across buffer slots and orientations a tie goes to the lower flat index (slot,
    then orientation).
    """

    name = "first-fit"

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        return [f.z, f.x, f.y]


class Dube2006(Heuristic):
    """``dube2006``: best-fit-decreasing items, first fit at pivot points (Dube & Kanavathy 2006).

    Dube & Kanavathy ("Optimizing three-dimensional bin packing through simulation",
    IASTED MS 2006; the heuristic row of Puche & Lee 2022) sort the items by decreasing
    volume, then put each one at the first *pivot point* where it fits without
    overlap, trying the pivots beside the packed boxes along the width, then on top of
    them, then behind them along the depth, and the rotations in a fixed order.

    Online with gravity this becomes:

    1. item: the largest-volume buffered item that has a feasible placement (with
       ``b = 1`` simply the next item);
    2. position: a pivot point read off the height map (see
       :attr:`PlacementFeatures.corner_group`): first the pivots beside a box along x
       (or the floor's corner), then those on top of a box, then those beside a box
       along y; within a class the lowest z, then x, then y (the packing order of
       boxes, which orders pivots in the original, is not observable);
    3. orientation: the first one in :data:`rlpack.envs.core.ORIENTATIONS` order;
    4. if no pivot is feasible, any feasible position in the same order (the original
       would open a new bin; here the item must go somewhere).
    """

    name = "dube2006"

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        return [-f.volume, f.corner_group, f.z, f.x, f.y, f.orientation]


class HeightmapMin(Heuristic):
    """``heightmap-min``: the placement where the height map's sum grows least (Wang & Hauser 2019).

    Wang & Hauser ("Stable bin packing of non-convex 3D objects with a robot
    manipulator", ICRA 2019) place each item where the sum of the height map after
    placement is smallest. The growth is ``w * l * (z + h) - sum(height_map under the
    footprint)``: the item's volume plus the empty space it covers. Ties go to the
    deepest-bottom-left position (lowest z, then x, then y). With a buffer the growth
    is compared across items as well, as written (it favours small items).
    """

    name = "heightmap-min"

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        return [f.growth, f.z, f.x, f.y]


class BoundaryRule(Heuristic):
    """``boundary-rule``: the placement touching the most bin walls and packed boxes.

    Zhao et al. (AAAI 2021) compare against a "boundary rule" heuristic that packs items
    against the boundary of what is already there. We implement it as the 3D form of
    the touching-perimeter rule (Lodi, Martello & Vigo 1999): maximise the area of the
    item's faces in contact with the floor or the boxes below (supported cells) and with
    the walls or packed boxes at its four sides. Ties go to the lowest z, then x, then y.
    """

    name = "boundary-rule"

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        return [-f.contact, f.z, f.x, f.y]


class OnlineBPH(Heuristic):
    """``onlinebph``: deepest-bottom-left empty space, best-matching item (Ha et al. 2017).

    Ha et al. ("An online packing heuristic for the three-dimensional container loading
    problem in dynamic environments and the Physical Internet", EvoApplications 2017)
    keep the empty maximal spaces (EMS) of the bin, visit them in deepest-bottom-left
    order, and put into the first EMS that can take one of the visible items the
    (item, orientation) that best matches it, at the EMS's corner.

    On a height map an EMS corner is a pivot point (a corner next to a box or on top of
    one, see :attr:`PlacementFeatures.corner_group`); its EMS is the free room to the next wall or
    taller cell along +x and +y and up to the ceiling. So:

    1. the space: the feasible pivot with the lowest z, then x, then y;
    2. the item: the (item, orientation) there with the smallest leftover margins
       (free run in +x + free run in +y + room above), then the largest volume;
    3. no feasible pivot: any feasible position in deepest-bottom-left order.
    """

    name = "onlinebph"

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        return [~f.is_pivot, f.z, f.x, f.y, f.margins, -f.volume]
