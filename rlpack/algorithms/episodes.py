"""Episode assembly: hold searched steps until their episode ends, then label them with z.

:class:`EpisodeAssembler` matches steps across collector batches by trajectory id and,
when an episode ends, gives each of its steps the target
``z = clamp(z_scale * (R - R_baseline) / 10, -1, 1)`` (Puche & Lee 2022, "Algorithm").
``_RecentEpisodes`` keeps the last episodes' figures for the logs. Used by
:class:`~rlpack.algorithms.AlphaBPP`.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

__all__ = ["EpisodeAssembler"]


class EpisodeAssembler:
    """Keep collected steps until their episode ends, then label them with ``z``.

    Steps are matched to episodes by the collector's ``("collector", "traj_ids")``,
    so an episode may span any number of batches (and workers). The episode return
    is ``10 * packed_volume / V`` at its last step (the sum of the env's rewards);
    the baseline is the ``episode_baseline`` the steps carry.

    Args:
        keys: the step entries to keep (observation, mask, MCTS policy).
        bin_volume: ``W * L * H``.
        z_scale: ``z = clamp(z_scale * (R - R_baseline) / 10, -1, 1)``.

    Examples:
        >>> asm = EpisodeAssembler(["height_map"], bin_volume=8)
        >>> batch = TensorDict({"height_map": torch.zeros(1, 2, 2, 2),
        ...     "episode_baseline": torch.full((1, 2), 5.0),
        ...     ("collector", "traj_ids"): torch.tensor([[7, 7]]),
        ...     ("next", "done"): torch.tensor([[[False], [True]]]),
        ...     ("next", "packed_volume"): torch.tensor([[2, 6]]),
        ...     ("next", "packed_items"): torch.tensor([[1, 2]])}, batch_size=[1, 2])
        >>> steps, episodes = asm.add(batch)
        >>> steps["z"].tolist(), episodes["return"].tolist(), len(asm.pending)
        ([0.25, 0.25], [7.5], 0)
    """

    def __init__(self, keys: list[str], bin_volume: int, z_scale: float = 1.0):
        self.keys = list(keys)
        self.bin_volume = int(bin_volume)
        self.z_scale = float(z_scale)
        self.pending: TensorDictBase | None = None

    def add(self, batch: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """Take a collected batch; return ``(finished steps with z, finished episodes)``.

        Finished steps hold :attr:`keys`, ``z`` and ``advantage`` (``R - R_baseline``,
        reward units); episodes hold ``return``, ``baseline``, ``packed_items``.
        """
        flat = batch.reshape(-1)
        steps = flat.select(*self.keys)
        steps.set("traj", flat.get(("collector", "traj_ids")).reshape(-1).long())
        steps.set("baseline", flat.get("episode_baseline").reshape(-1).float())
        if self.pending is not None and self.pending.shape[0]:
            steps = torch.cat([self.pending, steps.to(self.pending.device)], 0)
        done = flat.get(("next", "done")).reshape(-1)
        ids = flat.get(("collector", "traj_ids")).reshape(-1).long()[done]
        returns = flat.get(("next", "packed_volume")).reshape(-1)[done].float() * (10.0 / self.bin_volume)
        episodes = TensorDict({
            "return": returns,
            "baseline": flat.get("episode_baseline").reshape(-1)[done].float(),
            "packed_items": flat.get(("next", "packed_items")).reshape(-1)[done],
        }, batch_size=[int(done.sum())])
        order = ids.argsort()
        ids, returns_sorted = ids[order].to(steps.device), returns[order].to(steps.device)
        traj = steps.get("traj")
        finished = torch.isin(traj, ids)
        self.pending = steps[~finished]
        out = steps[finished]
        episode_return = returns_sorted[torch.searchsorted(ids, out.get("traj"))]
        advantage = episode_return - out.get("baseline")
        out.set("advantage", advantage)
        out.set("z", (self.z_scale * advantage / 10.0).clamp(-1.0, 1.0))
        return out.exclude("traj", "baseline"), episodes

    def state_dict(self) -> dict[str, Any]:
        """The unfinished steps (as a plain dict of tensors)."""
        return {"pending": None if self.pending is None else self.pending.to_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        pending = state["pending"]
        self.pending = None if pending is None else TensorDict(
            pending, batch_size=[len(pending["traj"])])


class _RecentEpisodes:
    """Per-episode numbers of the last ``size`` finished episodes (for the logs)."""

    FIELDS = ("utilization", "baseline_utilization", "packed_items", "beat", "kept")

    def __init__(self, size: int = 100):
        self.size = int(size)
        self.values = {f: torch.zeros(0, dtype=torch.float64) for f in self.FIELDS}
        self.count = 0

    def add(self, **values: Tensor) -> None:
        for f in self.FIELDS:
            self.values[f] = torch.cat([self.values[f], values[f].double().cpu()])[-self.size:]
        self.count += len(values[self.FIELDS[0]])

    def metrics(self) -> dict[str, float]:
        out = {"train/episodes": float(self.count)}
        if len(self.values["utilization"]):
            out.update({f"train/{f}": float(v.mean()) for f, v in self.values.items()})
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"values": {k: v.clone() for k, v in self.values.items()}, "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.values = {k: v.clone() for k, v in state["values"].items()}
        self.count = int(state["count"])
