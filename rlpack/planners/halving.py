"""Sequential halving at the root: an equal-budget alternative to PUCT for the root's choice.

With PUCT and a confident prior, the search visits an alternative root action only a
few times, so it decides on few draws of the hidden items. Sequential halving (Karnin
et al. 2013; used at the root by Danihelka et al. 2022, "Policy improvement by planning
with Gumbel") instead gives the ``m`` actions of highest prior equal shares of the
simulations, keeps the better half by score, and repeats until the budget is spent,
so the final comparison rests on many simulations per survivor. Below the root the
search stays PUCT.

An action's score is ``log p(a) + q_scale * Q(a)``: with scores relative to the greedy
baseline (``Q`` of one cell of volume is ``1 / V``), ``q_scale`` says how many nats of
prior one unit of ``Q`` outweighs. Greedy decisions (temperature 0) take the survivor
with the most visits and the highest score.

The schedule is a table, like mctx's "considered visits": at simulation ``s`` the root
picks, among the considered actions that have exactly ``schedule[s]`` visits, the one
of highest score. Ties at a round's start pick the highest scores first, so the top
half by score is what continues.

Examples:
    >>> visit_schedule(4, 12).tolist()
    [0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
    >>> visit_schedule(1, 3).tolist()
    [0, 1, 2]
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .tree import Tree, children_q


def visit_schedule(considered: int, simulations: int) -> Tensor:
    """Visit count the chosen root action has before each simulation: ``[simulations]`` int64.

    Round ``r`` has ``k = max(2, m / 2^r)`` survivors (all ``m`` in the first), each given
    ``max(1, S // (ceil(log2 m) * k))`` more visits; the last round repeats until ``S``.
    """
    m, S = int(considered), int(simulations)
    if m < 1 or S < 1:
        raise ValueError(f"need considered >= 1 and simulations >= 1, got {m}, {S}")
    if m == 1:
        return torch.arange(S, dtype=torch.long)
    rounds = math.ceil(math.log2(m))
    schedule: list[int] = []
    visits, k = 0, m
    while len(schedule) < S:
        for _ in range(max(1, S // (rounds * k))):
            schedule.extend([visits] * k)
            visits += 1
        k = max(2, k // 2)
    return torch.tensor(schedule[:S], dtype=torch.long)


def considered_mask(prior: Tensor, mask: Tensor, considered: int) -> Tensor:
    """The ``considered`` feasible actions of highest prior in each row (ties: lower index
    first): ``[R, A]`` bool."""
    m = min(int(considered), prior.shape[-1])
    order = torch.where(mask, prior, float("-inf")).sort(dim=-1, descending=True, stable=True).indices
    top = order[:, :m]
    chosen = torch.zeros_like(mask).scatter_(-1, top, True)
    return chosen & mask


def row_schedules(considered: Tensor, simulations: int) -> Tensor:
    """Each row's schedule for its number of considered actions ``[R]``: ``[R, S]`` int64."""
    m = int(considered.max().clamp(min=1))
    tables = torch.stack([visit_schedule(i, simulations) for i in range(1, m + 1)])
    return tables.to(considered.device)[(considered.clamp(min=1) - 1).long()]


def halving_scores(tree: Tree, considered: Tensor, q_scale: float) -> Tensor:
    """``log p(a) + q_scale * Q(a)`` at the root, ``-inf`` outside ``considered``: ``[R, A]``."""
    root = torch.zeros(considered.shape[0], dtype=torch.long, device=considered.device)
    prior = tree.children_prior[:, 0].clamp(min=1e-300).log()
    score = prior + float(q_scale) * children_q(tree, root)
    return torch.where(considered, score, float("-inf"))


def halving_select(tree: Tree, considered: Tensor, target_visits: Tensor, q_scale: float) -> Tensor:
    """Root action of one simulation: the best considered action with ``target_visits [R]``
    visits (the best considered one if none has that count)."""
    score = halving_scores(tree, considered, q_scale)
    due = tree.children_visits[:, 0].long() == target_visits[:, None]
    due_score = torch.where(due, score, float("-inf"))
    none_due = ~(due & considered).any(-1)
    return torch.where(none_due, score.argmax(-1), due_score.argmax(-1))


def halving_action(tree: Tree, considered: Tensor, q_scale: float) -> Tensor:
    """The decision: among the considered actions with the most visits, the highest score."""
    visits = torch.where(considered, tree.children_visits[:, 0].long(), -1)
    most = visits == visits.amax(-1, keepdim=True)
    return torch.where(most, halving_scores(tree, considered, q_scale), float("-inf")).argmax(-1)
