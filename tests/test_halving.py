"""Sequential halving at the root (rlpack.planners.halving): the schedule, the choices on
hand-made trees, and the planner with it (feasible, finds the tiny case's optimum)."""

from __future__ import annotations

import pytest
import torch

from rlpack.envs import PackingEnv
from rlpack.planners import MCTS
from rlpack.planners.halving import (considered_mask, halving_action, halving_select, row_schedules,
                                     visit_schedule)
from rlpack.planners.tree import empty_tree, expand

TINY_SEQ = [[2, 2, 1], [3, 3, 3], [2, 1, 1], [3, 3, 1], [3, 1, 3]]  # as in test_mcts.py
TINY_OPT = 42


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_schedule_rounds():
    """m=4, S=100: 4 x 12 visits, then the 2 survivors share the other 52 equally."""
    s = visit_schedule(4, 100)
    assert s.shape == (100,)
    assert s[:48].tolist() == [v for v in range(12) for _ in range(4)]
    assert s[48:].tolist() == [v for v in range(12, 38) for _ in range(2)]
    assert visit_schedule(1, 5).tolist() == [0, 1, 2, 3, 4]
    assert visit_schedule(8, 4).tolist() == [0, 0, 0, 0]  # budget below m: the first round is cut
    with pytest.raises(ValueError, match="considered >= 1"):
        visit_schedule(0, 10)


def test_row_schedules_follow_each_rows_count():
    rows = row_schedules(torch.tensor([1, 3, 4]), 12)
    assert rows[0].tolist() == visit_schedule(1, 12).tolist()
    assert rows[1].tolist() == visit_schedule(3, 12).tolist()
    assert rows[2].tolist() == visit_schedule(4, 12).tolist()


def test_considered_mask_is_the_feasible_top_m():
    prior = torch.tensor([[0.1, 0.5, 0.3, 0.1], [0.7, 0.1, 0.1, 0.1]], dtype=torch.float64)
    mask = torch.tensor([[True, False, True, True], [True, True, False, False]])
    assert considered_mask(prior, mask, 2).tolist() == [[True, False, True, False],
                                                        [True, True, False, False]]
    assert considered_mask(prior, mask, 9).tolist() == mask.tolist()  # m above A: all feasible


def _tree_with_children(prior, visits, values):
    """One root with children 1..len(prior) at actions 0..A-1 (visits, values given)."""
    A = len(prior)
    tree = empty_tree(1, A, A)
    tree.children_prior[0, 0] = torch.tensor(prior, dtype=torch.float64)
    rows = torch.zeros(1, dtype=torch.long)
    for a in range(A):
        expand(tree, rows, torch.zeros(1, dtype=torch.long), torch.tensor([a]), a + 1, torch.zeros(1))
        tree.children_visits[0, 0, a] = visits[a]
        tree.node_visits[0, a + 1] = visits[a]
        tree.node_values[0, a + 1] = values[a]
    return tree


def test_select_and_decide_on_a_hand_made_root():
    # log p: -0.36, -1.61, -2.30, -2.30; with q_scale 100: Q 0.02 on action 2 is +2 nats
    tree = _tree_with_children([0.7, 0.2, 0.1, 0.0], visits=[3, 3, 2, 0], values=[0.0, -0.01, 0.02, 0.0])
    considered = torch.tensor([[True, True, True, False]])
    # due at 2 visits: only action 2; due at 3: actions 0, 1 -> 0 (score -0.36 against -2.61)
    assert halving_select(tree, considered, torch.tensor([2]), 100.0).tolist() == [2]
    assert halving_select(tree, considered, torch.tensor([3]), 100.0).tolist() == [0]
    # nobody has 7 visits: the best considered score, action 2 (-2.30 + 2 = -0.30 > -0.36)
    assert halving_select(tree, considered, torch.tensor([7]), 100.0).tolist() == [2]
    # the decision: among the most visited (0 and 1), the highest score
    assert halving_action(tree, considered, 100.0).tolist() == [0]
    tree.node_values[0, 2] = 0.02  # action 1 now 0.02 above the top action: -1.61 + 2 > -0.36
    assert halving_action(tree, considered, 100.0).tolist() == [1]
    assert halving_action(tree, considered, 0.0).tolist() == [0]  # q_scale 0: the prior decides


def _play(env, planner):
    td = env.reset()
    while not td["done"].all():
        td = env.step(planner(td))["next"]
    return td


def test_halving_planner_finds_the_tiny_optimum_and_splits_its_visits():
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4), buffer_size=2, sequences=[TINY_SEQ])
    planner = MCTS(env, simulations=200, oracle=True, backend="torch", root_selection="halving",
                   considered_actions=64, q_scale=1000.0, seed=0)
    td = env.reset()
    first = planner(td.clone())
    visits = first["mcts_policy"][0] * 200
    assert int((visits > 0).sum()) == int(td["action_mask"][0].sum())  # every feasible action tried
    assert _play(env, planner)["packed_volume"].item() == TINY_OPT


def test_halving_never_infeasible_and_only_visits_considered_actions():
    env = PackingEnv(batch_size=3, bin_size=(5, 5, 4), buffer_size=2, rotations=1, generator="cut2",
                     size_range=(2, 3), seed=1, invalid_action="raise")
    planner = MCTS(env, simulations=12, root_selection="halving", considered_actions=4, seed=0)
    td = env.reset()
    out = planner(td.clone())
    visited = out["mcts_policy"] > 0
    assert (visited.sum(-1) <= 4).all() and not (visited & ~td["action_mask"]).any()
    assert out["action_mask"].gather(1, out["action"][:, None]).all()
    assert (_play(env, planner)["packed_items"] > 0).all()


def test_bad_halving_arguments_are_named():
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4))
    with pytest.raises(ValueError, match="root_selection must be"):
        MCTS(env, root_selection="gumbel")
    with pytest.raises(ValueError, match="considered_actions >= 1"):
        MCTS(env, root_selection="halving", considered_actions=0)
    with pytest.raises(ValueError, match="torch backend only"):
        MCTS(env, root_selection="halving", backend="numba")
