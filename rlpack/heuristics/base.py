"""The base class of every heuristic: rank the feasible candidates by keys, write ``action``."""

from __future__ import annotations

from typing import Sequence

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from rlpack.envs import core
from rlpack.envs.rules import SupportRule, get_rule
from rlpack.heuristics.features import PlacementFeatures, lexicographic_argmin

__all__ = ["Heuristic"]


class Heuristic(TensorDictModuleBase):
    """Base class: rank every feasible (slot, orientation, x, y) by :meth:`keys`, write ``action``.

    Subclasses implement :meth:`keys`, a list of ``[N, M, W, L]``-broadcastable tensors
    compared lexicographically (lower is better).

    Args:
        bin_size: ``(W, L, H)``.
        rotations: ``k`` of the env (0, 1 or 5).
        backend: placement-stats backend (``"auto"``, ``"numba"``, ``"torch"``).
        rules: the env's support rule (used by rules that look ahead).
    """

    in_keys = ["height_map", "buffer", "action_mask"]
    out_keys = ["action"]
    #: reads only what the robot sees (the planner issue adds oracle policies)
    oracle = False
    name = "heuristic"

    def __init__(self, bin_size: Sequence[int] = (10, 10, 10), rotations: int = 0,
                 backend: str = "auto", rules: str | SupportRule = "paper"):
        super().__init__()
        get_rule(rules)  # fail early on an unknown name
        self.rules = rules
        self.bin_size = tuple(int(s) for s in bin_size)
        if len(self.bin_size) != 3:
            raise ValueError(f"bin_size must be (W, L, H), got {bin_size!r}")
        core.check_rotations(int(rotations))
        self.rotations = int(rotations)
        self.backend = backend

    @classmethod
    def from_env(cls, env, **kwargs) -> "Heuristic":
        """Build for an env (takes its ``bin_size``, ``rotations`` and ``backend``)."""
        kwargs.setdefault("backend", getattr(env, "backend", "auto"))
        kwargs.setdefault("rules", getattr(env, "rules", "paper"))
        return cls(bin_size=env.bin_size, rotations=env.rotations, **kwargs)

    def keys(self, f: PlacementFeatures) -> list[Tensor]:
        """Ranking keys of every candidate, most important first (lower is better)."""
        raise NotImplementedError

    def _features(self, tensordict: TensorDictBase) -> PlacementFeatures:
        """:class:`PlacementFeatures` of the observation, after checking its shapes."""
        hm = tensordict.get("height_map")
        buffer = tensordict.get("buffer")
        mask = tensordict.get("action_mask")
        N, W, L = hm.shape
        if (W, L) != self.bin_size[:2]:
            raise ValueError(f"{type(self).__name__} was built for bin {self.bin_size}, "
                             f"got a height map of {W}x{L}")
        expected = buffer.shape[1] * core.check_rotations(self.rotations) * W * L
        if mask.shape[-1] != expected:
            raise ValueError(f"action_mask has {mask.shape[-1]} actions, expected {expected} "
                             f"for buffer {buffer.shape[1]} and rotations {self.rotations}")
        return PlacementFeatures(hm, buffer, self.bin_size[2], self.rotations, self.backend)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        f = self._features(tensordict)
        N, W, L = f.height_map.shape
        grid = tensordict.get("action_mask").reshape(N, -1, W, L)
        tensordict.set("action", lexicographic_argmin(self.keys(f), grid))
        return tensordict

    def extra_repr(self) -> str:
        return f"bin_size={self.bin_size}, rotations={self.rotations}"
