"""The heuristics under their first import path; they live in :mod:`rlpack.heuristics`.

Kept so ``from rlpack.policies.heuristics import FirstFit`` (and the other names)
goes on working.
"""

from rlpack.heuristics import (
    HEURISTICS,
    BestScore,
    BoundaryRule,
    Dube2006,
    FirstFit,
    HeightmapMin,
    Heuristic,
    OnlineBPH,
    PlacementFeatures,
    RandomFeasible,
    lexicographic_argmin,
)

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
