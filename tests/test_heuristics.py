"""Tests of rlpack.policies: heuristics pick feasible actions, follow their rules, read only observations."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from rlpack.envs import PackingEnv, core
from rlpack.policies import HEURISTICS, POLICIES, make_policy, register_policy
from rlpack.policies.heuristics import (
    BestScore,
    BoundaryRule,
    Dube2006,
    FirstFit,
    HeightmapMin,
    OnlineBPH,
    PlacementFeatures,
    RandomFeasible,
    lexicographic_argmin,
)
from rlpack.policies.lookahead import capacity, lowest_stable_rest

HIDDEN = ("sequence", "cursor", "buffer_index", "sequence_id")


def anything(supported, area, corners):
    """A permissive support rule for hand-made states: any support at all."""
    return supported > 0


def state(height_map, buffer, rotations=0, rule="paper"):
    """A TensorDict with just the observation keys a fair policy may read."""
    hm = torch.as_tensor(height_map, dtype=torch.long)[None]
    buf = torch.as_tensor(buffer, dtype=torch.long)[None]
    H = 4
    sizes = core.orient(buf, rotations).flatten(1, 2)
    mask = core.feasible_mask(hm, sizes, H, rule).flatten(1)
    return TensorDict({"height_map": hm, "buffer": buf, "action_mask": mask}, batch_size=[1])


def chosen(policy, td):
    slot, o, x, y = core.decode_action(int(policy(td)["action"]), bin_size=policy.bin_size,
                                       rotations=policy.rotations)
    return slot, o, x, y


# ------------------------------------------------------------------ feasibility
@pytest.mark.parametrize("name", sorted(HEURISTICS))
@pytest.mark.parametrize("b,k", [(1, 0), (3, 1)])
def test_every_heuristic_only_picks_feasible_actions(name, b, k):
    env = PackingEnv(batch_size=3, buffer_size=b, rotations=k, generator="rs", seed=1,
                     sequence_length=40)
    policy = make_policy(name, env)
    td = env.reset()
    steps = 0
    while not td["done"].all():
        td = policy(td)
        live = ~td["done"].squeeze(-1)
        assert td["action_mask"].gather(1, td["action"][:, None]).squeeze(1)[live].all()
        td = step_mdp(env.step(td))  # the env raises on an infeasible action too
        steps += 1
    assert steps > 3 and (td["packed_items"] > 0).all()


@pytest.mark.parametrize("name", sorted(HEURISTICS))
def test_heuristics_read_only_the_observation(name):
    env = PackingEnv(batch_size=4, buffer_size=2, rotations=1, generator="cut2", seed=3)
    td = env.reset()
    for _ in range(3):
        td = step_mdp(env.step(make_policy(name, env)(td)))
    full = make_policy(name, env)(td.clone())["action"]
    seen = make_policy(name, env)(td.exclude(*HIDDEN))["action"]
    assert torch.equal(full, seen)


def test_heuristics_are_deterministic():
    env = PackingEnv(batch_size=4, buffer_size=3, generator="cut1", seed=0)
    td = env.reset()
    for name in HEURISTICS:
        a = make_policy(name, env)(td.clone())["action"]
        b = make_policy(name, env)(td.clone())["action"]
        assert torch.equal(a, b), name


# --------------------------------------------------------------- rules, by hand
def test_first_fit_is_deepest_bottom_left():
    hm = [[2, 2, 2, 2], [2, 2, 2, 2], [0, 0, 0, 0], [0, 0, 0, 0]]
    assert chosen(FirstFit(bin_size=(4, 4, 4)), state(hm, [[2, 2, 1]])) == (0, 0, 2, 0)
    # a tie between buffer slots goes to the first slot
    assert chosen(FirstFit(bin_size=(4, 4, 4)), state(hm, [[2, 2, 1], [2, 2, 1]]))[0] == 0


def test_heightmap_min_picks_the_least_growth_not_the_lowest():
    # x=0 rests at z=2 on a flat top (growth 2), x=2 rests at z=1 over a gap (growth 3)
    td = state([[2], [2], [0], [1]], [[2, 1, 1]], rule=anything)
    policy = HeightmapMin(bin_size=(4, 1, 4), rules=anything)
    assert chosen(policy, td) == (0, 0, 0, 0)
    assert chosen(FirstFit(bin_size=(4, 1, 4)), td) == (0, 0, 2, 0)


def test_boundary_rule_maximises_contact():
    hm = torch.zeros(4, 4, dtype=torch.long)
    hm[2:, 2:] = 1  # a low block in the far corner
    td = state(hm, [[2, 2, 1]])
    # (0, 2) touches two walls and the block's side; (0, 0) only two walls
    assert chosen(BoundaryRule(bin_size=(4, 4, 4)), td) == (0, 0, 0, 2)
    assert chosen(FirstFit(bin_size=(4, 4, 4)), td) == (0, 0, 0, 0)


def test_dube2006_takes_the_largest_buffered_item_first():
    td = state(torch.zeros(4, 4), [[1, 1, 1], [2, 2, 2], [2, 1, 1]])
    assert chosen(Dube2006(bin_size=(4, 4, 4)), td) == (1, 0, 0, 0)


def test_dube2006_prefers_pivot_points():
    # on an empty floor the only pivot is the corner (0, 0); beside a box there are more
    f = PlacementFeatures(torch.zeros(1, 4, 4, dtype=torch.long), torch.tensor([[[1, 1, 1]]]), 4)
    assert f.is_pivot[0, 0].nonzero().tolist() == [[0, 0]]
    hm = torch.zeros(1, 5, 5, dtype=torch.long)
    hm[0, 1:3, 1:3] = 2  # a 2x2x2 box at (1, 1, 0)
    f = PlacementFeatures(hm, torch.tensor([[[1, 1, 1]]]), 4)
    group = f.corner_group[0, 0]
    assert group[0, 0] == 0  # the floor's corner
    assert group[3, 1] == 0  # beside the box along x
    assert group[1, 1] == 1  # on top of the box, at its corner
    assert group[1, 3] == 2  # beside the box along y
    assert group[4, 4] == 3 and group[0, 1] == 3  # open floor, along a wall: not pivots
    assert int(f.is_pivot.sum()) == 4


def test_onlinebph_fills_the_corner_space_with_the_best_match():
    td = state(torch.zeros(4, 4), [[2, 2, 1], [4, 2, 1]])
    # same corner, the 4x2 item leaves the least room: it matches the space best
    assert chosen(OnlineBPH(bin_size=(4, 4, 4)), td) == (1, 0, 0, 0)
    assert chosen(FirstFit(bin_size=(4, 4, 4)), td) == (0, 0, 0, 0)


def test_random_is_seeded_and_feasible():
    env = PackingEnv(batch_size=64, buffer_size=2, generator="rs", seed=0)
    td = env.reset()
    a = RandomFeasible.from_env(env, seed=5)(td.clone())["action"]
    b = RandomFeasible.from_env(env, seed=5)(td.clone())["action"]
    c = RandomFeasible.from_env(env, seed=6)(td.clone())["action"]
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert td["action_mask"].gather(1, a[:, None]).all()


def test_best_lookahead_keeps_more_item_types_placeable():
    env = PackingEnv(batch_size=16, generator="rs", seed=2)
    td = env.reset()
    for _ in range(6):  # a few items in, so the bins are uneven
        td = step_mdp(env.step(FirstFit.from_env(env)(td)))
    greedy = BestScore.from_env(env, weights={"capacity": 0, "wells": 0})
    look = BestScore.from_env(env, weights={"capacity": 1e6, "wells": 0}, top_k=50)

    def capacity_after(policy):
        nxt = env.step(policy(td.clone()))["next"]
        return capacity(nxt["height_map"], 10, "paper")

    live = ~td["done"].squeeze(-1)
    before, after = capacity_after(greedy), capacity_after(look)
    # the greedy choice is among the lookahead's candidates, so it can only do better
    assert (after[live] >= before[live]).all() and (after[live] > before[live]).any()


def test_best_preference_ranks_its_candidates_and_peaks_at_its_pick():
    """On a hand-made map with a 3-high step, the ranking is 1 at best's pick, (K-r)/K down
    its K candidates, and 0 on every other action, infeasible ones included."""
    td = state([[0, 0, 0, 0], [0, 0, 0, 0], [3, 3, 0, 0], [3, 3, 0, 0]], [[2, 2, 1], [1, 2, 2]])
    h = BestScore(bin_size=(4, 4, 4), top_k=5)
    p = h.preference(td)[0]
    mask = td["action_mask"][0]
    assert int(p.argmax()) == int(h(td.clone())["action"]) and float(p.max()) == 1.0
    assert torch.allclose(p[p > 0].sort().values, torch.tensor([0.2, 0.4, 0.6, 0.8, 1.0]))
    assert not p[~mask].any()
    one = state([[0] * 4] * 4, [[4, 4, 1]])  # a single feasible action: fewer than K
    assert h.preference(one)[0].tolist() == [1.0] + [0.0] * 15


@pytest.mark.parametrize("buffer_size, rotations, data, options", [
    (1, 0, "cut1", {}), (1, 1, "cut2", {}), (3, 0, "rs", {}), (2, 5, "cut2", {}),
    (3, 1, "rs", {"weights": {"gap": 0, "wells": 0, "volume": 2.0}, "top_k": 4}),
    (2, 0, "rs", {"top_k": 1}),
])
def test_compiled_best_ranking_equals_the_torch_path(buffer_size, rotations, data, options):
    """The numba ranking (both stages in one pass, :mod:`rlpack.heuristics.best_kernel`)
    gives the torch path's candidates, scores (bit for bit), ranking and pick on states of
    random play, across buffer sizes, rotations, weights and ``top_k``."""
    env = PackingEnv(batch_size=6, buffer_size=buffer_size, rotations=rotations, generator=data,
                     seed=7 * buffer_size + rotations)
    fast = BestScore.from_env(env, backend="numba", **options)
    slow = BestScore.from_env(env, backend="torch", **options)
    g = torch.Generator().manual_seed(0)
    td, checked = env.reset(), 0
    for step in range(14):
        if step % 3 == 0:
            (cf, vf), (cs, vs) = fast.ranked_candidates(td), slow.ranked_candidates(td)
            finite = torch.isfinite(vs)
            assert torch.equal(torch.isfinite(vf), finite)
            assert torch.equal(cf[finite], cs[finite]) and torch.equal(vf[finite], vs[finite])
            assert torch.equal(fast.preference(td), slow.preference(td))
            live = td["action_mask"].any(-1)
            assert torch.equal(fast(td.clone())["action"][live], slow(td.clone())["action"][live])
            checked += int(live.sum())
        mask = td["action_mask"].float() + 1e-12
        td = step_mdp(env.step(td.set("action", torch.multinomial(mask, 1, generator=g).squeeze(1))))
        if td["done"].all():
            break
    assert checked >= 12


def test_best_rejects_unknown_weights():
    with pytest.raises(ValueError, match="unknown weights"):
        BestScore(weights={"heigth": 1.0})


# ------------------------------------------------------------- building blocks
def test_lexicographic_argmin_breaks_ties_in_key_order_then_index():
    mask = torch.tensor([[True, True, True, True]])
    assert lexicographic_argmin([torch.tensor([[1, 0, 0, 0]]), torch.tensor([[0, 2, 1, 1]])], mask) == 2
    assert lexicographic_argmin([torch.zeros(1, 4)], mask) == 0
    assert lexicographic_argmin([torch.zeros(1, 4)], torch.zeros(1, 4, dtype=torch.bool)) == 0


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_features_match_brute_force(backend):
    g = torch.Generator().manual_seed(0)
    hm = torch.randint(0, 4, (2, 5, 4), generator=g)
    buffer = torch.tensor([[[2, 3, 1], [1, 1, 2]], [[3, 2, 2], [2, 2, 1]]])
    f = PlacementFeatures(hm, buffer, height=8, rotations=1, backend=backend)
    W, L = 5, 4
    for n in range(2):
        for m in range(f.sizes.shape[1]):
            w, l, h = f.sizes[n, m].tolist()
            for x in range(W - w + 1):
                for y in range(L - l + 1):
                    patch = hm[n, x:x + w, y:y + l]
                    z = int(patch.max())
                    assert f.footprint_sum[n, m, x, y] == patch.sum()
                    assert f.gap[n, m, x, y] == w * l * z - patch.sum()
                    padded = torch.nn.functional.pad(hm[n], (1, 1, 1, 1), value=8)
                    sides = [padded[x, 1 + y:1 + y + l], padded[x + w + 1, 1 + y:1 + y + l],
                             padded[1 + x:1 + x + w, y], padded[1 + x:1 + x + w, y + l + 1]]
                    contact = sum(int((s.clamp(max=z + h) - z).clamp(min=0).sum()) for s in sides)
                    assert f.side_contact[n, m, x, y] == contact
                    assert f.flush[n, m, x, y] == sum(int((s == z + h).sum()) for s in sides)
                    run_x = next((d for d in range(W - x - w) if hm[n, x + w + d, y:y + l].max() > z),
                                 W - x - w)
                    run_y = next((d for d in range(L - y - l) if hm[n, x:x + w, y + l + d].max() > z),
                                 L - y - l)
                    assert f.margins[n, m, x, y] == run_x + run_y + 8 - z - h


def test_lowest_stable_rest_backends_agree():
    g = torch.Generator().manual_seed(1)
    hm = torch.randint(0, 6, (12, 10, 10), generator=g) // 2 * 2
    fp = torch.cartesian_prod(torch.arange(2, 6), torch.arange(2, 6))
    for rule in ("paper", "zhao2021", "full", anything):
        assert torch.equal(lowest_stable_rest(hm, fp, 10, rule, "numba"),
                           lowest_stable_rest(hm, fp, 10, rule, "torch"))
    # maps of real play (every height, floor space and none), odd footprints, a full map
    env = PackingEnv(batch_size=24, generator="cut2", buffer_size=2, seed=4)
    td, maps = env.reset(), []
    for _ in range(14):
        td = step_mdp(env.step(BestScore.from_env(env)(td)))
        maps.append(td["height_map"])
    hm = torch.cat(maps + [torch.full((1, 10, 10), 10), torch.randint(0, 10, (8, 10, 10), generator=g)])
    fp = torch.tensor([[1, 1], [1, 7], [7, 1], [3, 5], [10, 10], [11, 2], [2, 2]])
    for rule in ("paper", "zhao2021"):
        assert torch.equal(lowest_stable_rest(hm, fp, 10, rule, "numba"),
                           lowest_stable_rest(hm, fp, 10, rule, "torch"))


def test_capacity_counts_item_types_that_still_fit():
    hm = torch.zeros(3, 10, 10, dtype=torch.long)
    hm[1] = 7  # only items up to 3 high
    hm[2, :, 1:] = 10  # a 10x1 strip: no footprint of side >= 2 fits
    assert capacity(hm, 10, "paper").tolist() == [1.0, 0.5, 0.0]


# --------------------------------------------------------------------- registry
def test_registry_errors_and_extension():
    env = PackingEnv(batch_size=1, generator="rs")
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        make_policy("nope", env)
    with pytest.raises(ValueError, match="does not take"):
        make_policy("first-fit", env, checkpoint="model.pt")
    register_policy("test-dblf", FirstFit.from_env)
    try:
        assert isinstance(make_policy("test-dblf", env), FirstFit)
        with pytest.raises(ValueError, match="already registered"):
            register_policy("test-dblf", FirstFit.from_env)
    finally:
        del POLICIES["test-dblf"]


def test_compiled_ranking_docstring_and_its_benchmark_agree_with_the_ops_path(tmp_path):
    """The kernel module's example runs; the ranking benchmark's rows say fused and
    ``fused=False`` gave the same ranking, and it writes its results file."""
    import doctest
    import json

    from rlpack.bench import ranking
    from rlpack.heuristics import best_kernel

    assert doctest.testmod(best_kernel).failed == 0
    row = ranking.measure_ranking(1, 1, 2, steps=2)
    assert row["equal"] and row["ms_fused"] > 0 and row["ms_ops"] > 0
    out = tmp_path / "ranking.json"
    ranking.main(["--quick", "--skip-search", "--out", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 6 and all(r["equal"] for r in rows)
