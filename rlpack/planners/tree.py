"""Batched search trees as preallocated arrays (mctx's layout) and the PUCT select / expand / backward steps.

One tree per batch row; node 0 is the root and node ``s + 1`` is the node that
simulation ``s`` adds (unused when that simulation ended in a known node).
Nothing is a Python object per node: every field is one tensor.

Fields (``N`` trees, ``S`` simulations, ``A`` flat actions):

    node_visits         [N, S+1]     int64   simulations through the node (root starts at 1:
                                             its first evaluation is the baseline itself)
    node_values         [N, S+1]     float64 mean backed-up score of the node
    parents             [N, S+1]     int64   parent node, -1 for the root and unused nodes
    action_from_parent  [N, S+1]     int64   flat action that led here, -1 for the root
    children_index      [N, S+1, A]  int32   child node of (node, action), -1 if not expanded
    children_prior      [N, S+1, A]  float64 prior p(a|s) set at expansion
    children_visits     [N, S+1, A]  int32   N(s, a)
    children_rewards    [N, S+1, A]  float32 reward of the transition (s, a) when expanded

``Q(s, a)`` is the child's ``node_values`` (0 when unvisited: "as good as the
baseline", since scores are relative to it). Scores are
``(episode return - baseline return) / 10`` in ``[-1, 1]`` (returns <= 10), so
``Q`` needs no min-max normalisation: the bounds are fixed.

All functions mutate the tree in place and are batched over rows; the
compiled search (:mod:`rlpack.planners.kernels`) does the same per row and
the tests check that both agree.

Examples:
    >>> import torch
    >>> tree = empty_tree(2, simulations=3, num_actions=4)
    >>> mask = torch.tensor([[True, True, False, False], [False, True, True, True]])
    >>> tree.children_prior[:, 0] = mask / mask.sum(-1, keepdim=True)
    >>> select_action(tree, torch.zeros(2, dtype=torch.long), mask, c_puct=1.0).tolist()
    [0, 1]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor


class Tree(NamedTuple):
    """The arrays of ``N`` search trees; see the module docstring for each field."""

    node_visits: Tensor
    node_values: Tensor
    parents: Tensor
    action_from_parent: Tensor
    children_index: Tensor
    children_prior: Tensor
    children_visits: Tensor
    children_rewards: Tensor

    @property
    def num_actions(self) -> int:
        return self.children_index.shape[-1]


def empty_tree(batch: int, simulations: int, num_actions: int, device: str | torch.device = "cpu") -> Tree:
    """A fresh tree of ``simulations + 1`` nodes per row; the root has one visit, value 0.

    Examples:
        >>> empty_tree(1, 10, 5).children_index.shape
        torch.Size([1, 11, 5])
    """
    N, S1, A = int(batch), int(simulations) + 1, int(num_actions)
    if N < 1 or S1 < 2 or A < 1:
        raise ValueError(f"need batch >= 1, simulations >= 1, actions >= 1; got {N}, {S1 - 1}, {A}")
    kw = dict(device=device)
    node_visits = torch.zeros(N, S1, dtype=torch.long, **kw)
    node_visits[:, 0] = 1
    return Tree(
        node_visits=node_visits,
        node_values=torch.zeros(N, S1, dtype=torch.float64, **kw),
        parents=torch.full((N, S1), -1, dtype=torch.long, **kw),
        action_from_parent=torch.full((N, S1), -1, dtype=torch.long, **kw),
        children_index=torch.full((N, S1, A), -1, dtype=torch.int32, **kw),
        children_prior=torch.zeros(N, S1, A, dtype=torch.float64, **kw),
        children_visits=torch.zeros(N, S1, A, dtype=torch.int32, **kw),
        children_rewards=torch.zeros(N, S1, A, dtype=torch.float32, **kw),
    )


def reset_tree(tree: Tree) -> Tree:
    """Empty ``tree`` in place for a new search, reusing its memory, and return it.

    The node fields and the root's children are reset; the children rows of the
    other nodes are reset when :func:`expand` (or the compiled search) creates the
    node, so rows of nodes a search never creates keep stale values.
    """
    tree.node_visits.zero_()
    tree.node_visits[:, 0] = 1
    tree.node_values.zero_()
    tree.parents.fill_(-1)
    tree.action_from_parent.fill_(-1)
    tree.children_index[:, 0] = -1
    tree.children_prior[:, 0] = 0.0
    tree.children_visits[:, 0] = 0
    tree.children_rewards[:, 0] = 0.0
    return tree


def children_q(tree: Tree, node: Tensor) -> Tensor:
    """``Q(s, a)`` for every action of ``node [N]``: ``[N, A]`` float64 (0 if unexpanded)."""
    rows = torch.arange(node.shape[0], device=node.device)
    child = tree.children_index[rows, node].long()  # [N, A]
    values = tree.node_values.gather(1, child.clamp(min=0))
    return torch.where(child >= 0, values, 0.0)


def puct_scores(tree: Tree, node: Tensor, mask: Tensor, c_puct: float) -> Tensor:
    """``U(s, a) = Q(s, a) + c_puct p(a|s) sqrt(N(s)) / (1 + N(s, a))``; ``-inf`` where ``mask`` is False.

    ``N(s)`` is the node's own visit count (``1 + sum_b N(s, b)``), so the prior
    already matters at a node's first selection.
    """
    rows = torch.arange(node.shape[0], device=node.device)
    prior = tree.children_prior[rows, node]
    visits = tree.children_visits[rows, node].double()
    sqrt_n = tree.node_visits[rows, node].double().sqrt()[:, None]
    u = children_q(tree, node) + c_puct * prior * sqrt_n / (1.0 + visits)
    return torch.where(mask, u, float("-inf"))


def select_action(tree: Tree, node: Tensor, mask: Tensor, c_puct: float) -> Tensor:
    """PUCT argmax over the feasible actions of each row's ``node`` (first index on ties)."""
    return puct_scores(tree, node, mask, c_puct).argmax(-1)


def expand(tree: Tree, rows: Tensor, parent: Tensor, action: Tensor, new_node: int | Tensor,
           reward: Tensor) -> None:
    """Link node ``new_node`` as the child ``(parent, action)`` in ``rows``; clear its own children.

    The new node's prior row is set separately (it needs the node's state).
    """
    new = torch.as_tensor(new_node, device=rows.device).expand(rows.shape)
    tree.children_index[rows, new] = -1
    tree.children_visits[rows, new] = 0
    tree.children_rewards[rows, new] = 0.0
    tree.children_prior[rows, new] = 0.0
    tree.children_index[rows, parent, action] = new.to(torch.int32)
    tree.parents[rows, new] = parent
    tree.action_from_parent[rows, new] = action
    tree.children_rewards[rows, parent, action] = reward.to(torch.float32)


def backward(tree: Tree, rows: Tensor, leaf: Tensor, value: Tensor) -> None:
    """Add one visit with score ``value [R]`` to every node from ``leaf [R]`` up to the root."""
    node = leaf.clone()
    value = value.double()
    while rows.numel():
        n = tree.node_visits[rows, node]
        tree.node_values[rows, node] = (tree.node_values[rows, node] * n + value) / (n + 1)
        tree.node_visits[rows, node] = n + 1
        parent = tree.parents[rows, node]
        up = (parent >= 0).nonzero().squeeze(-1)  # one read-back a level (indices, not masks)
        rows, node, parent, value = rows[up], node[up], parent[up], value[up]
        tree.children_visits[rows, parent, tree.action_from_parent[rows, node]] += 1
        node = parent


def root_policy(tree: Tree) -> Tensor:
    """Root visit distribution ``[N, A]`` float32 (the MCTS policy pi)."""
    visits = tree.children_visits[:, 0].float()
    return visits / visits.sum(-1, keepdim=True).clamp(min=1.0)


def root_action(tree: Tree, temperature: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
    """Root action: most visits (ties: higher Q, then lower index), or sampled at a temperature.

    Examples:
        >>> tree = empty_tree(1, 2, 3)
        >>> tree.children_visits[0, 0] = torch.tensor([1, 1, 0], dtype=torch.int32)
        >>> tree.children_index[0, 0] = torch.tensor([1, 2, -1], dtype=torch.int32)
        >>> tree.node_values[0, 1:] = torch.tensor([-0.5, 0.25], dtype=torch.float64)
        >>> root_action(tree).tolist()
        [1]
    """
    visits = tree.children_visits[:, 0].double()
    if temperature > 0:
        weights = (visits / visits.amax(-1, keepdim=True).clamp(min=1.0)).pow(1.0 / temperature)
        return torch.multinomial(weights, 1, generator=generator).squeeze(-1)
    root = torch.zeros(visits.shape[0], dtype=torch.long, device=visits.device)
    q = children_q(tree, root)
    best = visits == visits.amax(-1, keepdim=True)
    q = torch.where(best, q, float("-inf"))
    return q.argmax(-1)


def guarded_action(tree: Tree, action: Tensor, margin: float, cap: float = math.inf) -> Tensor:
    """``action [N]``, unless its root ``Q`` is less than ``margin`` above the ``Q`` of the
    root prior's top action, or ``cap`` or more above it: then that top action (the
    network's own choice, for a search whose prior is a network and no root noise).

    A search's most visited action often differs from its prior's by less than its
    leaves' noise; the guard keeps only the departures its scores back by ``margin``.
    The cap drops the departures backed by more than a value's estimates can be trusted
    with (a leaf far from the states the value was fitted on can read several points off).

    Examples:
        >>> tree = empty_tree(2, 2, 3)
        >>> tree.children_prior[:, 0] = torch.tensor([0.6, 0.3, 0.1], dtype=torch.float64)
        >>> tree.children_index[:, 0, :2] = torch.tensor([1, 2], dtype=torch.int32)
        >>> tree.node_values[:, 1:] = torch.tensor([[0.0, 0.005], [0.0, 0.02]], dtype=torch.float64)
        >>> guarded_action(tree, torch.tensor([1, 1]), 0.01).tolist()
        [0, 1]
        >>> guarded_action(tree, torch.tensor([1, 1]), 0.0, cap=0.01).tolist()
        [1, 0]
    """
    rows = torch.arange(action.shape[0], device=action.device)
    q = children_q(tree, torch.zeros_like(rows))
    top = tree.children_prior[:, 0].argmax(-1)
    gap = q[rows, action] - q[rows, top]
    backed = (gap >= float(margin)) & (gap < float(cap))
    return torch.where(backed | (action == top), action, top)


def merge_worlds(tree: Tree, worlds: int) -> Tree:
    """One root-level tree per group of ``worlds`` consecutive rows (a determinized search's
    trees of one decision): root visits summed, each root action's value the visit-weighted
    mean of its values, the prior and the root's value averaged. Its node ``a + 1`` is root
    action ``a``'s child; nothing below the root is kept.

    Examples:
        >>> tree = empty_tree(2, 1, 2)
        >>> for row, (action, value) in enumerate([(0, 0.5), (1, -0.25)]):
        ...     tree.children_index[row, 0, action] = 1
        ...     tree.children_visits[row, 0, action] = 1
        ...     tree.node_values[row, 1] = value
        >>> merged = merge_worlds(tree, 2)
        >>> root = torch.zeros(1, dtype=torch.long)
        >>> merged.children_visits[:, 0].tolist(), children_q(merged, root).tolist()
        ([[1, 1]], [[0.5, -0.25]])
    """
    W = int(worlds)
    if W < 1 or tree.node_visits.shape[0] % W:
        raise ValueError(f"worlds must divide the tree's {tree.node_visits.shape[0]} rows, got {worlds!r}")
    N, A, dev = tree.node_visits.shape[0] // W, tree.num_actions, tree.node_visits.device
    root = torch.zeros(N * W, dtype=torch.long, device=dev)
    visits = tree.children_visits[:, 0].long()  # [N*W, A]
    q_sum = (children_q(tree, root) * visits).reshape(N, W, A).sum(1)
    visits = visits.reshape(N, W, A).sum(1)
    merged = empty_tree(N, A, A, dev)
    actions = torch.arange(A, device=dev)
    merged.node_visits[:, 0] = 1 + visits.sum(-1)
    merged.node_values[:, 0] = tree.node_values[:, 0].reshape(N, W).mean(-1)
    merged.node_visits[:, 1:] = visits
    merged.node_values[:, 1:] = q_sum / visits.clamp(min=1)
    merged.parents[:, 1:] = torch.where(visits > 0, 0, -1)
    merged.action_from_parent[:, 1:] = torch.where(visits > 0, actions, -1)
    merged.children_index[:, 0] = torch.where(visits > 0, actions + 1, -1).to(torch.int32)
    merged.children_prior[:, 0] = tree.children_prior[:, 0].reshape(N, W, A).mean(1)
    merged.children_visits[:, 0] = visits.to(torch.int32)
    return merged
