"""Tests of the MCTS planner: tree arithmetic, the two backends agree, optimality on a tiny bin,
feasibility, no peeking at hidden items, beats its heuristic, TorchRL collector and networks."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import torch

from rlpack.envs import PackingEnv
from rlpack.planners import MCTS, ItemModel, make_mcts
from rlpack.planners.items import (SequenceTails, hidden_count, seen_volume, simulated_sequence,
                                   visible_sequence)
from rlpack.planners.tree import (backward, children_q, empty_tree, expand, puct_scores, reset_tree,
                                  root_action, root_policy, select_action)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


pytestmark = pytest.mark.usefixtures("one_torch_thread")

# a 4x4x4 bin, b=2: first-fit's first action (slot 0 in the corner) can reach at most 6
# cells; the optimum, 42, needs the 3x3x3 item (slot 1) first: actions 16, 17, 20, 21
# (found by exhaustive search; see test_exhaustive_optimum_of_the_tiny_case)
TINY_SEQ = [[2, 2, 1], [3, 3, 3], [2, 1, 1], [3, 3, 1], [3, 1, 3]]
TINY_OPT = 42
TINY_BEST_FIRST = [16, 17, 20, 21]


def _exhaustive(env: PackingEnv) -> dict[int, int]:
    """Best final packed volume after each first action (breadth-first over every action)."""
    from rlpack.planners.rollout import EnvModel

    model = EnvModel(env)
    td = env.reset()
    result = {}
    for a in td["action_mask"][0].nonzero().squeeze(-1).tolist():
        first = td.clone()
        first["action"] = torch.tensor([a])
        front, best = model.step(first), 0
        while front.shape[0]:
            mask = front["action_mask"]
            rows, acts = mask.nonzero(as_tuple=True)
            ended = ~mask.any(-1)
            if ended.any():
                best = max(best, int(front["packed_volume"][ended].max()))
            if rows.numel() == 0:
                break
            nxt = front[rows].clone()
            nxt["action"] = acts
            front = model.step(nxt)
        result[a] = best
    return result


def _play(env: PackingEnv, policy, td=None):
    """Run ``policy`` to the end of every row; check each action against the mask."""
    td = env.reset() if td is None else td
    first = None
    while not bool(td["done"].all()):
        td = policy(td)
        live = ~td["done"].reshape(-1)
        assert td["action_mask"].gather(1, td["action"][:, None])[live].all()
        first = td.clone() if first is None else first
        td = env.step(td)["next"]
    return td, first


# ------------------------------------------------------------------------------ tree
def test_puct_formula_and_masking():
    tree = empty_tree(1, simulations=4, num_actions=3)
    tree.children_prior[0, 0] = torch.tensor([0.2, 0.5, 0.3], dtype=torch.float64)
    tree.node_visits[0, 0] = 4
    tree.children_visits[0, 0] = torch.tensor([2, 1, 0], dtype=torch.int32)
    tree.children_index[0, 0] = torch.tensor([1, 2, -1], dtype=torch.int32)
    tree.node_values[0, 1:3] = torch.tensor([0.5, -0.1], dtype=torch.float64)
    node = torch.zeros(1, dtype=torch.long)
    mask = torch.tensor([[True, True, False]])
    u = puct_scores(tree, node, mask, c_puct=1.0)
    assert u[0, 0].item() == pytest.approx(0.5 + 0.2 * 2 / 3)
    assert u[0, 1].item() == pytest.approx(-0.1 + 0.5 * 2 / 2)
    assert u[0, 2].item() == float("-inf")  # infeasible: never chosen, however large its prior
    assert select_action(tree, node, mask, 1.0).tolist() == [0]  # 0.633 > 0.4
    assert select_action(tree, node, mask, 3.0).tolist() == [1]  # 1.4 > 0.9: exploration wins


def test_expand_backward_and_root_outputs():
    tree = empty_tree(2, simulations=3, num_actions=2)
    rows = torch.arange(2)
    expand(tree, rows, torch.zeros(2, dtype=torch.long), torch.tensor([1, 0]), 1,
           torch.tensor([0.5, 0.25]))
    backward(tree, rows, torch.ones(2, dtype=torch.long), torch.tensor([0.4, -0.2]))
    assert tree.node_visits[:, :2].tolist() == [[2, 1], [2, 1]]
    assert tree.node_values[:, 1].tolist() == pytest.approx([0.4, -0.2])
    assert tree.node_values[:, 0].tolist() == pytest.approx([0.2, -0.1])  # root: mean with its 0
    assert tree.children_visits[:, 0].tolist() == [[0, 1], [1, 0]]
    assert root_policy(tree).tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert root_action(tree).tolist() == [1, 0]
    g = torch.Generator().manual_seed(0)
    assert root_action(tree, temperature=1.0, generator=g).tolist() == [1, 0]
    reset_tree(tree)
    assert tree.node_visits[:, 0].tolist() == [1, 1] and int(tree.children_visits[:, 0].sum()) == 0
    with pytest.raises(ValueError, match="simulations"):
        empty_tree(1, 0, 3)


# ----------------------------------------------------------------------------- items
def test_item_models():
    m = ItemModel.uniform((2, 5))
    assert m.types.shape == (64, 3) and m.min_volume == 8
    draws = m.sample((3, 4, 5), generator=torch.Generator().manual_seed(0))
    assert draws.dtype == torch.int16 and draws.shape == (3, 4, 5)
    sizes = m.sizes(draws)
    assert sizes.min() >= 2 and sizes.max() <= 5
    e = ItemModel.empirical([torch.tensor([[2, 2, 2], [2, 2, 2], [3, 3, 3], [0, 0, 0]])], name="train")
    assert e.types.tolist() == [[2, 2, 2], [3, 3, 3]] and e.name == "empirical:train"
    d = e.sample((2000,), generator=torch.Generator().manual_seed(1))
    assert 0.6 < float((d == 0).double().mean()) < 0.73
    with pytest.raises(ValueError, match="no items"):
        ItemModel.empirical([torch.zeros(2, 3, dtype=torch.long)])
    with pytest.raises(ValueError, match="size_range"):
        ItemModel.uniform((3, 2))
    assert hidden_count((10, 10, 10), torch.tensor([0]), m, extra=3) == 1000 // 8 + 3


def test_sequence_tails_continue_a_training_sequence_from_the_volume_seen():
    a = torch.tensor([[2, 2, 2], [3, 3, 3], [2, 2, 3], [0, 0, 0]])  # volumes 8, 27, 12
    b = torch.tensor([[3, 3, 3], [2, 2, 2]])  # volumes 27, 8
    tails = SequenceTails([a, b], name="train")
    assert tails.name == "tails:train" and tails.types.tolist() == [[2, 2, 2], [2, 2, 3], [3, 3, 3]]
    assert tails.probs.tolist() == pytest.approx([0.4, 0.2, 0.4])  # the i.i.d. fallback
    assert tails.bank.tolist() == [[0, 2, 1], [2, 0, -1]] and tails.prefix.tolist() == [
        [0, 8, 35, 47], [0, 27, 35, 35]]
    seen = torch.tensor([0, 8, 30, 47, 40])
    draws = tails.sample_hidden((5, 200, 3), seen, generator=torch.Generator().manual_seed(0))
    assert draws.dtype == torch.int16 and draws.shape == (5, 200, 3)
    found = [{tuple(tails.sizes(d).prod(-1).tolist()) for d in tree} for tree in draws]
    assert found[0] == {(8, 27, 12), (27, 8, 0)}  # from the start of either sequence
    assert found[1] == {(27, 12, 0), (27, 8, 0)}  # a: after its first item; b: 0 is nearer than 27
    assert found[2] == {(12, 0, 0), (8, 0, 0)}  # a: 35 is nearest; b: 27
    assert found[3] == {(0, 0, 0)}  # both ended: a at 47, b at 35
    assert found[4] == {(12, 0, 0), (0, 0, 0)}  # a: 35 is nearer than 47; b ended
    with pytest.raises(ValueError, match="no items"):
        SequenceTails([torch.zeros(2, 3, dtype=torch.long)])


def test_seen_volume_counts_packed_buffered_and_lookahead_items():
    seqs = torch.tensor([[[3, 3, 2], [2, 2, 2], [3, 2, 2], [2, 3, 3], [2, 2, 2]]])
    env = PackingEnv(batch_size=1, bin_size=(6, 6, 6), buffer_size=2, lookahead=1,
                     sequences=seqs, size_range=(2, 3))
    td = env.reset()
    assert seen_volume(td).tolist() == [18 + 8 + 12]  # buffer: items 0, 1; lookahead: item 2
    td = env.step(td.set("action", td["action_mask"].long().argmax(-1)))["next"]
    assert td["packed_volume"].tolist() in ([18], [8])
    assert seen_volume(td).tolist() == [18 + 8 + 12 + 18]  # item 3 entered the lookahead


def test_simulated_sequence_visible_then_drawn():
    cursor = torch.tensor([2, 0])
    look = torch.tensor([[[4, 4, 4]], [[5, 5, 5]]])
    vis = visible_sequence(look, cursor, 3)
    assert vis.tolist() == [[[0, 0, 0], [0, 0, 0], [4, 4, 4]], [[5, 5, 5], [0, 0, 0], [0, 0, 0]]]
    m = ItemModel(torch.tensor([[1, 1, 2], [2, 2, 1]]))
    seq = simulated_sequence(vis, cursor + 1, torch.tensor([[1, 0], [0, 0]]), m)
    assert seq[0, 2].tolist() == [4, 4, 4] and seq[0, 3:5].tolist() == [[2, 2, 1], [1, 1, 2]]
    assert seq[1, 0].tolist() == [5, 5, 5] and seq[1, 1:3].tolist() == [[1, 1, 2], [1, 1, 2]]


# -------------------------------------------------------------------------- backends
def _trees_equal(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if name == "children_rewards":
            assert torch.allclose(x, y), name
        else:
            assert torch.equal(x, y), name


@pytest.mark.parametrize("oracle", [True, False])
def test_torch_and_numba_searches_agree(oracle):
    env = PackingEnv(batch_size=3, bin_size=(6, 6, 6), buffer_size=2, rotations=1, lookahead=1,
                     generator="rs", size_range=(2, 3), seed=3)
    td = env.reset()
    td = env.step(env.rand_action(td))["next"]  # not the empty bin
    out = {}
    for backend in ("torch", "numba"):
        planner = MCTS(env, simulations=10, oracle=oracle, backend=backend, seed=5)
        assert planner.backend == backend
        out[backend] = (planner(td.clone()), planner._workspace)  # the tree of that search
    _trees_equal(out["torch"][1], out["numba"][1])
    for key in ("action", "mcts_policy", "root_value", "baseline_return"):
        assert torch.equal(out["torch"][0][key], out["numba"][0][key]), key


def test_pure_python_kernel_agrees_with_torch():
    """The compiled search with the JIT off (plain Python) builds the same tree as the torch path."""
    code = textwrap.dedent("""
        import torch
        from rlpack.envs import PackingEnv
        from rlpack.planners import MCTS
        env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), buffer_size=2, generator="rs",
                         size_range=(1, 2), seed=0, backend="torch")
        td = env.reset()
        res = []
        for oracle in (True, False):
            trees = [MCTS(env, simulations=5, oracle=oracle, backend=b, seed=1).search(td.clone())[0]
                     for b in ("torch", "numba")]
            res.append(all(torch.allclose(getattr(trees[0], f).double(), getattr(trees[1], f).double())
                           for f in trees[0]._fields))
        print(res)
    """)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "[True, True]"


# ------------------------------------------------------------------------ optimality
def test_exhaustive_optimum_of_the_tiny_case():
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4), buffer_size=2, sequences=[TINY_SEQ])
    best = _exhaustive(env)
    assert max(best.values()) == TINY_OPT
    assert sorted(a for a, v in best.items() if v == TINY_OPT) == TINY_BEST_FIRST
    assert best[0] < TINY_OPT  # first-fit's first action (slot 0 at the corner) loses


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_oracle_planner_finds_the_optimum(backend):
    env = PackingEnv(batch_size=1, bin_size=(4, 4, 4), buffer_size=2, sequences=[TINY_SEQ])
    from rlpack.policies import make_policy

    ff, _ = _play(env, make_policy("first-fit", env))
    assert int(ff["packed_volume"][0]) < TINY_OPT
    planner = MCTS(env, simulations=100, oracle=True, backend=backend, seed=0)
    final, first = _play(env, planner)
    assert int(final["packed_volume"][0]) == TINY_OPT
    share = float(first["mcts_policy"][0, TINY_BEST_FIRST].sum())
    assert share > 0.6  # the visits concentrate on the optimal first moves
    assert int(first["action"][0]) in TINY_BEST_FIRST


# ----------------------------------------------------------------------- feasibility
@pytest.mark.parametrize("oracle", [True, False])
def test_never_infeasible_over_episodes(oracle):
    env = PackingEnv(batch_size=4, bin_size=(6, 6, 6), buffer_size=3, rotations=1,
                     generator="cut2", size_range=(1, 3), seed=2, invalid_action="raise")
    final, first = _play(env, MCTS(env, simulations=16, oracle=oracle, seed=0))
    assert (final["packed_items"] > 0).all()
    assert torch.allclose(first["mcts_policy"].sum(-1), torch.ones(4))
    assert (first["mcts_policy"][~first["action_mask"]] == 0).all()


def _with_hidden(td, sequence):
    out = td.clone()
    out["sequence"] = sequence
    return out


@pytest.mark.parametrize("backend,items", [("numba", "uniform"), ("torch", "uniform"),
                                           ("numba", "tails"), ("torch", "tails")])
def test_non_oracle_never_reads_hidden_items(backend, items):
    """Outputs depend only on what the robot sees: a planted marker changes nothing."""
    seqs = torch.tensor([[[3, 3, 2], [2, 2, 2], [3, 2, 2]] + [[2, 3, 3]] * 17,
                         [[2, 2, 3], [3, 3, 3], [2, 3, 2]] + [[3, 3, 2]] * 17])
    item_model = SequenceTails([torch.tensor([[2, 2, 3], [3, 3, 3], [2, 2, 2]] * 4)]) if (
        items == "tails") else None
    env = PackingEnv(batch_size=2, bin_size=(6, 6, 6), buffer_size=1, lookahead=1,
                     sequences=seqs, size_range=(2, 3))
    td = env.reset()  # buffer = item 0, lookahead = item 1; items 2.. are hidden
    marked = td["sequence"].clone()
    marked[:, 2:] = 1  # a marker size the item model never draws ([1, 1, 1])
    outs = []
    for sequence in (td["sequence"], marked):
        planner = MCTS(env, simulations=8, oracle=False, backend=backend, seed=7,
                       item_model=item_model)
        visible, hidden_from, draws = planner._streams(td, planner._root_state(td))
        for s in range(draws.shape[1]):
            stream = simulated_sequence(visible, hidden_from, draws[:, s], planner.item_model)
            assert not (stream == 1).all(-1).any()  # the marker never reaches a simulation
        outs.append(planner(_with_hidden(td, sequence)))
    for key in ("action", "mcts_policy", "root_value", "baseline_return"):
        assert torch.equal(outs[0][key], outs[1][key]), key
    # without any hidden key at all, it still runs (it cannot have read them)
    bare = td.exclude("sequence", "buffer_index", "sequence_id")
    planner = MCTS(env, simulations=8, oracle=False, backend=backend, seed=7, item_model=item_model)
    assert torch.equal(planner(bare)["action"], outs[0]["action"])
    # an oracle does read them: the same planted change moves its baseline's return
    vals = [MCTS(env, simulations=8, oracle=True, backend=backend, seed=7)(
        _with_hidden(td, s))["baseline_return"] for s in (td["sequence"], marked)]
    assert not torch.equal(vals[0], vals[1])
    with pytest.raises(ValueError, match="oracle=True reads the hidden"):
        MCTS(env, simulations=4, oracle=True)(bare)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_worlds_with_one_possible_future_are_copies_of_one_search(backend):
    """With one item type every draw is the same future: W determinized worlds of S
    simulations are W copies of the one tree (visits W times, the same values), and one
    world is the ordinary search."""
    env = PackingEnv(batch_size=2, bin_size=(6, 6, 6), buffer_size=1, rotations=1,
                     generator="rs", size_range=(2, 2), seed=3)
    td = env.step(env.rand_action(env.reset()))["next"]
    items = ItemModel.uniform((2, 2))

    def search(**kw):
        planner = MCTS(env, item_model=items, backend=backend, seed=5, **kw)
        return planner(td.clone()), planner.search(td.clone())[0]

    (plain, plain_tree), (one, one_tree), (three, three_tree) = (
        search(simulations=8), search(simulations=8, worlds=1), search(simulations=24, worlds=3))
    visits = plain_tree.children_visits[:, 0]
    assert torch.equal(one_tree.children_visits[:, 0], visits)
    assert torch.equal(three_tree.children_visits[:, 0], 3 * visits)
    root = torch.zeros(2, dtype=torch.long)
    assert torch.allclose(children_q(three_tree, root), children_q(plain_tree, root))
    for out in (one, three):
        for key in ("action", "mcts_policy", "root_value", "baseline_return"):
            assert torch.allclose(out[key], plain[key]), key


def test_worlds_play_feasible_episodes_and_halving_takes_them():
    env = PackingEnv(batch_size=2, bin_size=(5, 5, 5), buffer_size=2, rotations=1,
                     generator="rs", size_range=(2, 3), seed=4)
    for root_selection in ("puct", "halving"):
        planner = MCTS(env, simulations=12, worlds=3, seed=1, root_selection=root_selection,
                       backend="torch")
        final, _ = _play(env, planner)
        assert (final["packed_volume"] > 0).all()
    with pytest.raises(ValueError, match="worlds must be 0 or in"):
        MCTS(env, simulations=4, worlds=5)
    with pytest.raises(ValueError, match="worlds must be 0 or in"):
        MCTS(env, simulations=4, worlds=2, oracle=True)


def test_not_worse_than_its_heuristic():
    """Seeded RS episodes, non-oracle: MCTS with first-fit rollouts vs first-fit alone.

    RS is where the default item model (uniform over the size range) is the true one;
    on CUT streams a uniform model is wrong and the planner can lose (see the results).
    """
    from rlpack.data import make_sequences
    from rlpack.policies import make_policy

    gains = []
    for buffer_size in (1, 3):
        seqs = make_sequences("rs", 16, seed=11)
        env = PackingEnv(batch_size=16, sequences=seqs, buffer_size=buffer_size)
        ff, _ = _play(env, make_policy("first-fit", env))
        env = PackingEnv(batch_size=16, sequences=seqs, buffer_size=buffer_size)
        mc, _ = _play(env, MCTS(env, simulations=100, rollout_policy="first-fit", seed=0))
        gains.append(float(mc["packed_volume"].double().mean() - ff["packed_volume"].double().mean()))
    assert min(gains) >= 0, gains


# ------------------------------------------------------------------------ TorchRL use
def test_runs_in_a_torchrl_collector():
    from torchrl.collectors import Collector

    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), buffer_size=2, generator="rs",
                     size_range=(1, 2), seed=0)
    planner = make_mcts(env, simulations=8, seed=0)
    collector = Collector(env, planner, frames_per_batch=8, total_frames=16,
                          auto_register_policy_transforms=False)  # the planner keeps no recurrent state
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch["mcts_policy"].shape[-1] == env.num_actions
        assert batch["action_mask"].gather(-1, batch["action"][..., None]).all()
        assert torch.allclose(batch["mcts_policy"].sum(-1), torch.ones(batch.shape))


def test_network_prior_rollouts_and_value_leaves(tmp_path):
    from rlpack.models import from_env, make_policy_value, save_checkpoint

    env = PackingEnv(batch_size=2, bin_size=(5, 5, 4), buffer_size=2, rotations=1,
                     generator="rs", size_range=(2, 3), seed=0)
    net = from_env(env, "tiny").eval()
    prior, value = make_policy_value(net)
    td = env.reset()
    for kwargs in (dict(rollout_policy="prior"), dict(rollout_policy="first-fit"),
                   dict(rollout_policy="prior", leaf_eval="value", value_net=value),
                   dict(rollout_policy="prior", network_dtype=torch.bfloat16)):
        planner = MCTS(env, simulations=4, prior_net=prior, seed=0, **kwargs)
        assert planner.backend == "torch"
        out = planner(td.clone())
        assert out["action_mask"].gather(1, out["action"][:, None]).all()
        assert (out["root_value"].abs() <= 1).all()
    path = save_checkpoint(tmp_path / "net.pt", net)
    planner = make_mcts(env, simulations=2, rollout_policy="prior", checkpoint=path, oracle=True)
    assert planner.prior_net is not None and planner(td.clone())["action"].shape == (2,)
    assert make_mcts(env, simulations=2, checkpoint=path, leaf_eval="value").value_net is not None
    with pytest.raises(ValueError, match="need a checkpoint"):
        make_mcts(env, rollout_policy="prior")


def test_item_data_file_gives_an_empirical_model(tmp_path):
    from rlpack.data import save_sequences

    path = tmp_path / "train.json"
    save_sequences(path, [torch.tensor([[2, 2, 2], [3, 3, 3]])])
    env = PackingEnv(batch_size=1, generator="rs")
    planner = make_mcts(env, simulations=2, item_data=path)
    assert planner.item_model.name == "empirical:train.json"
    assert planner.item_model.types.tolist() == [[2, 2, 2], [3, 3, 3]]
    tails = make_mcts(env, simulations=2, item_data=path, item_tails=True).item_model
    assert tails.name == "tails:train.json" and tails.bank.tolist() == [[0, 1]]
    with pytest.raises(ValueError, match="item_data"):
        make_mcts(env, simulations=2, item_tails=True)


# ---------------------------------------------------------------------- odds and ends
def test_seeds_noise_baseline_key_and_done_rows():
    env = PackingEnv(batch_size=3, buffer_size=2, generator="rs", seed=4)
    td = env.reset()
    a = MCTS(env, simulations=10, seed=1, dirichlet_alpha=0.3)(td.clone())
    b = MCTS(env, simulations=10, seed=1, dirichlet_alpha=0.3)(td.clone())
    for key in ("action", "mcts_policy", "root_value"):
        assert torch.equal(a[key], b[key])
    planner = MCTS(env, simulations=10, seed=1, dirichlet_alpha=0.3)
    tree, _ = planner.search(td.clone())
    prior = tree.children_prior[:, 0]
    assert torch.allclose(prior.sum(-1), torch.ones(3, dtype=torch.float64))
    assert (prior[~td["action_mask"]] == 0).all()
    # a given per-episode baseline: the same tree, scores shifted by a constant; the output
    # key carried forward by step_mdp is not read back
    carried = MCTS(env, simulations=10, seed=1)(td.clone())
    again = MCTS(env, simulations=10, seed=1)(carried.clone())
    assert torch.equal(again["root_value"], carried["root_value"])
    base = MCTS(env, simulations=10, oracle=True, seed=1)(td.clone())
    shifted = td.clone()
    shifted["episode_baseline"] = base["baseline_return"] - 1.0  # 1 reward unit = 0.1 score
    out = MCTS(env, simulations=10, oracle=True, seed=1)(shifted)
    assert torch.equal(out["action"], base["action"])
    assert torch.allclose(out["root_value"], base["root_value"] + 0.1, atol=1e-6)
    # done rows are left alone
    td2 = td.clone()
    td2["done"][1] = True
    out = MCTS(env, simulations=4, seed=0)(td2)
    assert out["mcts_policy"][1].sum() == 0 and out["action"][1] == 0


def test_bad_arguments_are_named():
    env = PackingEnv(batch_size=1)
    with pytest.raises(ValueError, match="simulations"):
        MCTS(env, simulations=0)
    with pytest.raises(ValueError, match="leaf_eval"):
        MCTS(env, leaf_eval="oracle")
    with pytest.raises(ValueError, match="value_net"):
        MCTS(env, leaf_eval="value")
    with pytest.raises(ValueError, match="prior_net"):
        MCTS(env, rollout_policy="prior")
    with pytest.raises(ValueError, match="backend='numba' needs"):
        MCTS(env, rollout_policy="dube2006", backend="numba")
    with pytest.raises(ValueError, match="unknown policy"):
        MCTS(env, rollout_policy="no-such-heuristic")
    planner = MCTS(PackingEnv(batch_size=1, buffer_size=2), simulations=2)
    with pytest.raises(ValueError, match="action_mask has"):
        planner(env.reset())
    assert MCTS(env, rollout_policy="dube2006").backend == "torch"


def test_logits_policy_temperature():
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from rlpack.planners.rollout import LogitsPolicy
    logits = torch.tensor([[0.0, 1.0, 0.5, 3.0], [2.0, 0.0, 0.0, 1.9]])
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    net = TensorDictModule(lambda m: logits, in_keys=["action_mask"], out_keys=["logits"])
    td = TensorDict({"action_mask": mask}, batch_size=[2])
    greedy = LogitsPolicy(net, temperature=0.0, generator=torch.Generator().manual_seed(0))
    assert greedy(td.clone())["action"].tolist() == [1, 0]  # masked argmax
    sharp = LogitsPolicy(net, temperature=0.05, generator=torch.Generator().manual_seed(0))
    draws = torch.stack([sharp(td.clone())["action"] for _ in range(50)])
    assert (draws[:, 0] == 1).all() and set(draws[:, 1].tolist()) <= {0, 3}
    with pytest.raises(ValueError, match="temperature"):
        LogitsPolicy(net, temperature=-0.5)


def test_prior_temperature_flattens_the_network_prior():
    """The root prior is softmax(masked logits / T); T needs a network and must be positive."""
    from tensordict.nn import TensorDictModule

    env = PackingEnv(batch_size=2, bin_size=(5, 5, 4), generator="rs", size_range=(2, 3), seed=0)
    td = env.reset()
    row = torch.linspace(0.0, 4.0, env.num_actions)
    net = TensorDictModule(lambda m: row.expand(m.shape[0], -1).clone(), in_keys=["action_mask"],
                           out_keys=["logits"])
    logits = row.expand(2, -1)
    mask = td["action_mask"]
    for T in (1.0, 3.0):
        planner = MCTS(env, simulations=3, prior_net=net, rollout_policy="prior", prior_temperature=T)
        tree, _ = planner.search(td.clone())
        expected = torch.softmax(torch.where(mask, logits / T, float("-inf")).double(), -1)
        assert torch.allclose(tree.children_prior[:, 0], expected)
    with pytest.raises(ValueError, match="prior_temperature must be > 0"):
        MCTS(env, prior_net=net, rollout_policy="prior", prior_temperature=0.0)
    with pytest.raises(ValueError, match="prior_temperature needs a prior_net"):
        MCTS(env, prior_temperature=2.0)


def test_switch_margin_keeps_the_prior_top_unless_the_search_backs_its_move():
    """With a margin no score can reach the search plays its prior's top action; with 0 it
    plays its most visited one; a cap below every departure's backing keeps the top action
    too, one above every score changes nothing; both guard the greedy choice only."""
    from tensordict.nn import TensorDictModule

    env = PackingEnv(batch_size=3, bin_size=(5, 5, 4), generator="rs", size_range=(2, 3), seed=2)
    td = env.reset()
    row = torch.linspace(0.0, 1.0, env.num_actions)  # a flat prior: the search departs often
    net = TensorDictModule(lambda m: row.expand(m.shape[0], -1).clone(), in_keys=["action_mask"],
                           out_keys=["logits"])
    top = torch.where(td["action_mask"], row, float("-inf")).argmax(-1)
    kwargs = dict(simulations=16, prior_net=net, rollout_policy="first-fit", oracle=True, seed=0)
    free = MCTS(env, **kwargs)(td.clone())
    guarded = MCTS(env, switch_margin=2.0, **kwargs)(td.clone())  # scores lie in [-1, 1]
    assert torch.equal(guarded["action"], top)
    assert torch.equal(guarded["mcts_policy"], free["mcts_policy"])  # the search itself is the same
    assert not torch.equal(free["action"], top)
    capped = MCTS(env, switch_margin=1e-13, switch_cap=1e-12, **kwargs)(td.clone())  # a window no Q gap is in
    assert torch.equal(capped["action"], top)
    assert torch.equal(MCTS(env, switch_cap=2.0, **kwargs)(td.clone())["action"], free["action"])
    for bad in (dict(switch_margin=-0.1), dict(switch_margin=0.01, temperature=1.0)):
        with pytest.raises(ValueError, match="switch_margin"):
            MCTS(env, **bad)
    for bad in (dict(switch_cap=0.0), dict(switch_margin=0.02, switch_cap=0.01), dict(switch_cap=0.1, temperature=1.0)):
        with pytest.raises(ValueError, match="switch_cap"):
            MCTS(env, **bad)
