"""Heuristic packing policies: batched TorchRL modules that score every placement and pick the best.

Every heuristic here is a :class:`tensordict.nn.TensorDictModuleBase` that reads
only the observation keys ``height_map``, ``buffer`` and ``action_mask`` (never
the hidden ``sequence``) and writes ``action``. It scores every candidate
``(buffer slot, orientation, x, y)`` of the flat action space at once, as
``[N, b*(k+1), W, L]`` tensors built from
:func:`rlpack.envs.core.placement_stats` on the oriented buffer sizes, and picks
the feasible candidate that is best under its rule.

Ranking is lexicographic over a list of keys (lower is better, see
:func:`lexicographic_argmin`); a final tie goes to the lowest flat action index,
so every heuristic is deterministic. With a buffer (``b > 1``) or rotations
(``k > 0``) each rule compares all (item, orientation, position) triples, so
the choice of item is part of the rule.

Modules: :mod:`~rlpack.heuristics.features` (what the rules rank on),
:mod:`~rlpack.heuristics.base` (the base class), :mod:`~rlpack.heuristics.classic`
(rules from the literature), :mod:`~rlpack.heuristics.best` (this project's own),
:mod:`~rlpack.heuristics.lookahead` (which item types still fit). This package
imports neither :mod:`rlpack.policies` nor :mod:`rlpack.planners`; both use it.

Names (see :data:`HEURISTICS`): ``random``, ``first-fit``, ``dube2006``,
``heightmap-min``, ``boundary-rule``, ``onlinebph``, ``best`` (this project's own
weighted score with a one-step lookahead, the strongest here). Contact and
flushness use a compiled (numba) kernel on CPU and torch elsewhere; both give the
same numbers.

Examples:
    >>> from rlpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, buffer_size=3, generator="cut2", seed=0)
    >>> policy = FirstFit.from_env(env)
    >>> td = policy(env.reset())
    >>> bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    True
"""

from __future__ import annotations

from rlpack.heuristics.base import Heuristic
from rlpack.heuristics.best import BestScore
from rlpack.heuristics.classic import (
    BoundaryRule,
    Dube2006,
    FirstFit,
    HeightmapMin,
    OnlineBPH,
    RandomFeasible,
)
from rlpack.heuristics.features import PlacementFeatures, lexicographic_argmin

__all__ = [
    "BestScore",
    "BoundaryRule",
    "Dube2006",
    "FirstFit",
    "HEURISTICS",
    "HeightmapMin",
    "Heuristic",
    "OnlineBPH",
    "PlacementFeatures",
    "RandomFeasible",
    "lexicographic_argmin",
]

#: name -> heuristic class (the names ``make_policy`` and the planner's rollouts accept)
HEURISTICS: dict[str, type[Heuristic]] = {
    cls.name: cls
    for cls in (RandomFeasible, FirstFit, Dube2006, HeightmapMin, BoundaryRule, OnlineBPH,
                BestScore)
}
