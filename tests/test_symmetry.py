"""Tests of rlpack.transforms: the bin's symmetry group on packing data (issue 4).

A small numpy reference of the packing world (drop a box at its FLB, a per-cell
feasibility mask with the paper's support rule) is the ground truth: for random
reachable states, feasible actions and every group element, stepping from
``g(s)`` with ``g(a)`` must give ``g(next state)``, and the mask of ``g(s)`` must
be ``g(mask(s))``. The same check runs through the real env when it imports.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from rlpack.transforms import (
    INVERSE_TABLE,
    MULTIPLICATION_TABLE,
    RandomSymmetry,
    SymmetryExpand,
    SymmetryKeys,
    allowed_elements,
    apply_symmetry,
    compose,
    inverse,
    linear_part,
    orientation_permutation,
    orientation_table,
    transformed_bin_size,
)
from rlpack.transforms import gathers as sym
from rlpack.transforms import group, symmetry

ORIENT = {
    0: [(0, 1, 2)],
    1: [(0, 1, 2), (1, 0, 2)],
    5: [(0, 1, 2), (1, 0, 2), (0, 2, 1), (2, 0, 1), (1, 2, 0), (2, 1, 0)],
}
SQUARE = (5, 5, 6)
RECT = (4, 6, 6)


# ----------------------------------------------------------------- reference
def ref_place(hm: np.ndarray, size, x: int, y: int) -> tuple[np.ndarray, int]:
    """Drop a box of (oriented) size (w, l, h) with FLB (x, y): it rests on the max height."""
    w, l, h = (int(v) for v in size)
    z = int(hm[x : x + w, y : y + l].max())
    new = hm.copy()
    new[x : x + w, y : y + l] = z + h
    return new, z


def ref_supported(region: np.ndarray, z: int) -> bool:
    """The paper's rule: >60% at z with 4 corners, >80% with >=3, or >95%; floor always."""
    if z == 0:
        return True
    at = region == z
    frac = at.mean()
    corners = int(at[0, 0]) + int(at[0, -1]) + int(at[-1, 0]) + int(at[-1, -1])
    return bool((frac > 0.6 and corners == 4) or (frac > 0.8 and corners >= 3) or frac > 0.95)


def ref_mask(hm: np.ndarray, buffer: np.ndarray, k: int, height: int) -> np.ndarray:
    """Flat mask [b*(k+1)*W*L]: the box fits walls and ceiling and is supported."""
    W, L = hm.shape
    perms = ORIENT[k]
    mask = np.zeros((len(buffer), len(perms), W, L), dtype=bool)
    for s, item in enumerate(buffer):
        if not item.any():
            continue
        for o, p in enumerate(perms):
            w, l, h = item[list(p)]
            for x in range(W - w + 1):
                for y in range(L - l + 1):
                    region = hm[x : x + w, y : y + l]
                    z = int(region.max())
                    mask[s, o, x, y] = z + h <= height and ref_supported(region, z)
    return mask.reshape(-1)


def ref_decode(a: int, bin_size, k: int) -> tuple[int, int, int, int]:
    W, L = bin_size[:2]
    k1 = len(ORIENT[k])
    return a // (k1 * W * L), (a // (W * L)) % k1, (a // L) % W, a % L


def random_hm(rng: np.random.Generator, bin_size, n_boxes: int) -> np.ndarray:
    """A reachable-looking height map: random boxes dropped at random places."""
    W, L, H = bin_size
    hm = np.zeros((W, L), dtype=np.int64)
    for _ in range(n_boxes):
        w, l = rng.integers(1, W + 1), rng.integers(1, L + 1)
        h = rng.integers(1, 3)
        x, y = rng.integers(0, W - w + 1), rng.integers(0, L - l + 1)
        new, z = ref_place(hm, (w, l, h), x, y)
        if z + h <= H:
            hm = new
    return hm


def random_batch(rng, bin_size, k: int, n: int = 6, b: int = 3, empty_slot: bool = True) -> TensorDict:
    """States with masks, a policy supported on the mask, a feasible action, extras."""
    W, L, H = bin_size
    k1 = len(ORIENT[k])
    hms, bufs, masks = [], [], []
    while len(hms) < n:
        hm = random_hm(rng, bin_size, int(rng.integers(0, 8)))
        side = max(W, L)
        buf = np.stack(
            [rng.integers(1, side + 1, size=b), rng.integers(1, side + 1, size=b), rng.integers(1, 4, size=b)], 1
        ).astype(np.int64)
        if empty_slot and rng.random() < 0.3:
            buf[rng.integers(b)] = 0
        mask = ref_mask(hm, buf, k, H)
        if mask.any():
            hms.append(hm)
            bufs.append(buf)
            masks.append(mask)
    mask_t = torch.as_tensor(np.stack(masks))
    policy = torch.rand(mask_t.shape, generator=torch.Generator().manual_seed(int(rng.integers(1 << 30))))
    policy = policy * mask_t
    policy = policy / policy.sum(-1, keepdim=True)
    action = torch.multinomial(mask_t.float(), 1).squeeze(-1)
    td = TensorDict(
        height_map=torch.as_tensor(np.stack(hms)),
        buffer=torch.as_tensor(np.stack(bufs)),
        lookahead=torch.as_tensor(rng.integers(0, 4, size=(n, 2, 3))),
        sequence=torch.as_tensor(rng.integers(0, 4, size=(n, 7, 3))),
        action_mask=mask_t,
        mcts_policy=policy,
        action=action,
        value=torch.rand(n),
        batch_size=[n],
    )
    # the last placement: the box of `action` placed into the state (any valid box works)
    sizes, poss = [], []
    for i in range(n):
        s, o, x, y = ref_decode(int(action[i]), bin_size, k)
        size = td["buffer"][i, s][list(ORIENT[k][o])]
        _, z = ref_place(td["height_map"][i].numpy(), size.numpy(), x, y)
        sizes.append(size)
        poss.append(torch.tensor([x, y, z]))
    td["placed_size"] = torch.stack(sizes)
    td["placed_position"] = torch.stack(poss)
    assert td["height_map"].shape[-2:] == (W, L) and td["action_mask"].shape[-1] == b * k1 * W * L
    return td


def assert_td_equal(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=f"entry {key!r} differs")


CASES = [(bs, k) for bs in (SQUARE, RECT) for k in (0, 1, 5)]


# ---------------------------------------------------------------- group laws
def test_tables_form_the_dihedral_group():
    mul = np.array(MULTIPLICATION_TABLE)
    assert all(sorted(r) == list(range(8)) for r in mul)  # a Latin square
    assert all(sorted(c) == list(range(8)) for c in mul.T)
    for g, h, f in itertools.product(range(8), repeat=3):
        assert mul[mul[g, h], f] == mul[g, mul[h, f]]
    for g in range(8):
        assert mul[0, g] == mul[g, 0] == g
        assert mul[g, INVERSE_TABLE[g]] == mul[INVERSE_TABLE[g], g] == 0
        np.testing.assert_array_equal(linear_part(compose(g, 1)), linear_part(g) @ linear_part(1))
    assert compose(1, 1) == 2 and inverse(1) == 3 and all(inverse(g) == g for g in range(4, 8))
    assert not all(mul[g, h] == mul[h, g] for g in range(8) for h in range(8))  # non-abelian


def test_point_action_matches_the_spec():
    """g=1 turns (x, y) counter-clockwise: the cell (x, y) of W x L goes to (L-1-y, x)."""
    W, L = 3, 4
    hm = torch.arange(W * L).view(1, W, L)
    td = TensorDict(height_map=hm, batch_size=[1])
    out = apply_symmetry(td, 1, bin_size=(W, L, 9), rotations=0)["height_map"][0]
    assert out.shape == (L, W)
    for x, y in itertools.product(range(W), range(L)):
        assert out[L - 1 - y, x] == hm[0, x, y]
    out = apply_symmetry(td, 4, bin_size=(W, L, 9), rotations=0)["height_map"][0]
    for x, y in itertools.product(range(W), range(L)):
        assert out[W - 1 - x, y] == hm[0, x, y]  # mirror x
    torch.testing.assert_close(
        apply_symmetry(td, 1, bin_size=(W, L, 9), rotations=0)["height_map"],
        torch.rot90(hm, 1, dims=(1, 2)),
    )


def test_orientation_permutation():
    assert orientation_table(5) == ORIENT[5]
    for k in (0, 1):
        assert all(orientation_permutation(g, k) == list(range(k + 1)) for g in range(8))
    d = np.array([2, 3, 5])
    for g in range(8):
        sigma = orientation_permutation(g, 5)
        gd = d[[1, 0, 2]] if g % 2 else d
        for o, p in enumerate(ORIENT[5]):
            placed = d[list(p)]
            g_placed = placed[[1, 0, 2]] if g % 2 else placed
            np.testing.assert_array_equal(gd[list(ORIENT[5][sigma[o]])], g_placed)


@pytest.mark.parametrize("bin_size,k", CASES)
def test_composition_identity_inverse(bin_size, k):
    rng = np.random.default_rng(1)
    td = random_batch(rng, bin_size, k)
    assert_td_equal(apply_symmetry(td, 0, bin_size=bin_size, rotations=k), td)
    for g in range(8):
        bg = transformed_bin_size(bin_size, g)
        img = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        assert_td_equal(apply_symmetry(img, inverse(g), bin_size=bg, rotations=k), td)
        for h in range(8):
            both = apply_symmetry(img, h, bin_size=bg, rotations=k)
            assert_td_equal(both, apply_symmetry(td, compose(h, g), bin_size=bin_size, rotations=k))


@pytest.mark.parametrize("bin_size,k", CASES)
def test_probability_mass_and_values_kept(bin_size, k):
    td = random_batch(np.random.default_rng(2), bin_size, k)
    for g in range(8):
        out = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        torch.testing.assert_close(out["mcts_policy"].sum(-1), td["mcts_policy"].sum(-1))
        torch.testing.assert_close(
            out["mcts_policy"].sort(-1).values, td["mcts_policy"].sort(-1).values, rtol=0, atol=0
        )
        assert torch.equal(out["action_mask"].sum(-1), td["action_mask"].sum(-1))
        # the action's entry moves with it
        rows = torch.arange(td.shape[0])
        assert out["action_mask"][rows, out["action"]].all()
        torch.testing.assert_close(
            out["mcts_policy"][rows, out["action"]], td["mcts_policy"][rows, td["action"]]
        )


# --------------------------------------------------------------- equivariance
@pytest.mark.parametrize("bin_size,k", CASES)
def test_equivariance_against_reference(bin_size, k):
    """step(g(s), g(a)) == g(step(s, a)) and mask(g(s)) == g(mask(s)), every g."""
    W, L, H = bin_size
    td = random_batch(np.random.default_rng(3), bin_size, k, n=8)
    nexts, zs = [], []
    for i in range(td.shape[0]):
        s, o, x, y = ref_decode(int(td["action"][i]), bin_size, k)
        size = td["buffer"][i, s].numpy()[list(ORIENT[k][o])]
        nxt, z = ref_place(td["height_map"][i].numpy(), size, x, y)
        nexts.append(nxt)
        zs.append(z)
    next_td = TensorDict(height_map=torch.as_tensor(np.stack(nexts)), batch_size=td.batch_size)
    for g in range(8):
        bg = transformed_bin_size(bin_size, g)
        img = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        img_next = apply_symmetry(next_td, g, bin_size=bin_size, rotations=k)["height_map"]
        for i in range(td.shape[0]):
            hm_g, buf_g = img["height_map"][i].numpy(), img["buffer"][i].numpy()
            assert hm_g.shape == bg[:2]
            np.testing.assert_array_equal(ref_mask(hm_g, buf_g, k, H), img["action_mask"][i].numpy())
            a_g = int(img["action"][i])
            assert img["action_mask"][i, a_g]
            s, o, x, y = ref_decode(a_g, bg, k)
            size = buf_g[s][list(ORIENT[k][o])]
            stepped, z = ref_place(hm_g, size, x, y)
            np.testing.assert_array_equal(stepped, img_next[i].numpy())
            assert z == zs[i]
            # the recorded placement is the image placement
            np.testing.assert_array_equal(img["placed_size"][i].numpy(), size)
            np.testing.assert_array_equal(img["placed_position"][i].numpy(), [x, y, z])


@pytest.mark.parametrize("k", [0, 1, 5])
def test_one_hot_maps_like_the_action(k):
    bin_size = RECT
    td = random_batch(np.random.default_rng(4), bin_size, k)
    onehot = torch.nn.functional.one_hot(td["action"], td["action_mask"].shape[-1]).float()
    for g in range(8):
        out = apply_symmetry(td.set("mcts_policy", onehot), g, bin_size=bin_size, rotations=k)
        assert torch.equal(out["mcts_policy"].argmax(-1), out["action"])
        assert torch.equal(out["mcts_policy"].sum(-1), torch.ones(td.shape[0]))


def test_unfitting_action_and_cells_are_zeroed():
    W, L = 4, 4
    buf = torch.tensor([[[3, 1, 1]]])
    # FLB (2, 0) with w=3 does not fit: the action has no image, the map entry is dropped
    a = torch.tensor([(2 * L) + 0])
    pol = torch.zeros(1, W * L)
    pol[0, 2 * L] = 1.0
    td = TensorDict(buffer=buf, action=a, mcts_policy=pol, batch_size=[1])
    out = apply_symmetry(td, 2, bin_size=(W, L, 4), rotations=0)
    assert out["action"].item() == -1 and out["mcts_policy"].sum() == 0
    # fitting positions under a half turn: x'' = W - x - w, y'' = L - y - l
    mask = torch.zeros(1, W, L, dtype=torch.bool)
    mask[0, :2, :] = True
    out = apply_symmetry(
        TensorDict(buffer=buf, action_mask=mask.view(1, -1), batch_size=[1]), 2, bin_size=(W, L, 4), rotations=0
    )
    assert out["action_mask"].view(W, L)[:2].all() and not out["action_mask"].view(W, L)[2:].any()


def test_per_sample_elements_batch_dims_and_copies():
    bin_size, k = SQUARE, 1
    td = random_batch(np.random.default_rng(5), bin_size, k, n=8)
    td["nested"] = TensorDict(value=torch.arange(8), batch_size=[8])
    g = torch.arange(8).flip(0)
    out = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
    for i in range(8):
        assert_td_equal(out[i], apply_symmetry(td[i], int(g[i]), bin_size=bin_size, rotations=k))
    assert out["value"] is td["value"] and torch.equal(out["nested", "value"], td["nested", "value"])
    # 2-D batch
    td2 = td.reshape(2, 4)
    out2 = apply_symmetry(td2, g.view(2, 4), bin_size=bin_size, rotations=k)
    assert_td_equal(out2.reshape(8), out)
    # the input is not modified
    before = td.clone()
    apply_symmetry(td, 3, bin_size=bin_size, rotations=k)
    assert_td_equal(td, before)


def test_unflattened_maps_and_custom_keys():
    bin_size, k = SQUARE, 1
    W, L, _ = bin_size
    td = random_batch(np.random.default_rng(6), bin_size, k)
    b = td["buffer"].shape[1]
    flat = apply_symmetry(td, 5, bin_size=bin_size, rotations=k)
    custom = TensorDict(
        hm=td["height_map"],
        items=td["buffer"],
        visits=td["mcts_policy"].view(-1, b, k + 1, W, L),
        prior=td["mcts_policy"],
        batch_size=td.batch_size,
    )
    keys = SymmetryKeys(height_map="hm", buffer="items", mcts_policy="visits", extra_action_maps=("prior",))
    out = apply_symmetry(custom, 5, bin_size=bin_size, rotations=k, keys=keys)
    assert torch.equal(out["hm"], flat["height_map"]) and torch.equal(out["items"], flat["buffer"])
    assert torch.equal(out["visits"].flatten(1), flat["mcts_policy"])
    assert torch.equal(out["prior"], flat["mcts_policy"])


@pytest.mark.parametrize("bin_size,k", [(RECT, 5), (SQUARE, 1)])
def test_row_table_blocking_and_arithmetic_paths_agree(bin_size, k, monkeypatch):
    td = random_batch(np.random.default_rng(7), bin_size, k, n=7)
    square = bin_size[0] == bin_size[1]
    gs = [torch.randint(8, td.shape, generator=torch.Generator().manual_seed(0))] if square else []
    outs = [apply_symmetry(td, g, bin_size=bin_size, rotations=k) for g in list(range(8)) + gs]
    size = td["action_mask"].shape[-1]
    monkeypatch.setattr(sym, "_CHUNK_ENTRIES", 4 * size)  # blocks of 4 samples, a ragged last one
    for g, ref in zip(list(range(8)) + gs, outs):
        assert_td_equal(apply_symmetry(td, g, bin_size=bin_size, rotations=k), ref)
    monkeypatch.setattr(sym, "_ROW_TABLE_LIMIT", 0)
    for g, ref in zip(list(range(8)) + gs, outs):
        assert_td_equal(apply_symmetry(td, g, bin_size=bin_size, rotations=k), ref)


def test_errors_and_allowed_elements():
    assert allowed_elements(SQUARE) == tuple(range(8))
    assert allowed_elements(RECT) == (0, 2, 4, 6)
    assert allowed_elements(RECT, allow_shape_change=True) == tuple(range(8))
    assert transformed_bin_size(RECT, 3) == (6, 4, 6)
    td = random_batch(np.random.default_rng(8), RECT, 0, n=2)
    with pytest.raises(ValueError, match="mix"):
        apply_symmetry(td, torch.tensor([0, 1]), bin_size=RECT, rotations=0)
    with pytest.raises(ValueError):
        apply_symmetry(td, 8, bin_size=RECT, rotations=0)
    with pytest.raises(ValueError, match="does not match"):
        apply_symmetry(td, 0, bin_size=SQUARE, rotations=0)
    with pytest.raises(ValueError, match="shape"):
        SymmetryExpand(RECT, 0, allow_shape_change=True)
    with pytest.raises(KeyError):
        apply_symmetry(td.exclude("buffer"), 0, bin_size=RECT, rotations=0)


# ---------------------------------------------------------- replay buffers
def make_rb(capacity: int = 1000) -> TensorDictPrioritizedReplayBuffer:
    return TensorDictPrioritizedReplayBuffer(
        alpha=0.7, beta=0.5, storage=LazyTensorStorage(capacity), priority_key="td_error", eps=1e-8
    )


def tree_priorities(rb, index: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(rb._sampler._sum_tree[index.numpy()])


@pytest.mark.parametrize("bin_size", [SQUARE, RECT])
def test_expand_transform_stores_every_image_with_its_priority(bin_size):
    k, n = 1, 5
    td = random_batch(np.random.default_rng(9), bin_size, k, n=n)
    td["td_error"] = torch.rand(n) + 0.1
    td["next"] = apply_symmetry(td.select("height_map", "buffer", "action_mask"), 0, bin_size=bin_size, rotations=k)
    td["next", "height_map"] = td["height_map"] + 1
    rb = make_rb()
    t = SymmetryExpand(bin_size, k, element_key="g")
    rb.append_transform(t)
    els = allowed_elements(bin_size)
    index = rb.extend(td)
    assert len(rb) == n * len(els) == index.numel()
    stored = rb.storage[: len(rb)]
    assert torch.equal(stored["g"], torch.tensor(els).repeat(n))
    for i, j in itertools.product(range(n), range(len(els))):
        row = stored[i * len(els) + j].exclude("index", "g")
        ref = apply_symmetry(td[i], els[j], bin_size=bin_size, rotations=k)
        ref["next"] = apply_symmetry(td[i]["next"], els[j], bin_size=bin_size, rotations=k)
        assert_td_equal(row.exclude("td_error"), ref.exclude("td_error"))
    alpha, eps = rb._sampler._alpha, rb._sampler._eps
    expected = (td["td_error"].repeat_interleave(len(els)) + eps) ** alpha
    torch.testing.assert_close(tree_priorities(rb, index), expected)
    # sample, then update the priorities of the sampled images only
    sample = rb.sample(16)
    assert sample.batch_size == (16,) and "index" in sample.keys() and "priority_weight" in sample.keys()
    sample["td_error"] = torch.full((16,), 5.0)
    rb.update_tensordict_priority(sample)
    idx = sample["index"].unique()
    torch.testing.assert_close(tree_priorities(rb, idx), torch.full((len(idx),), 5.0 + eps) ** alpha)
    rb.update_priority(torch.tensor([0, 1]), torch.tensor([0.5, 0.25]))
    torch.testing.assert_close(tree_priorities(rb, torch.tensor([0, 1])), torch.tensor([0.5, 0.25]) ** alpha)
    # the identity is applied at sampling time
    assert t(td) is td


@pytest.mark.parametrize("bin_size", [SQUARE, RECT])
def test_random_transform_keeps_index_and_weights(bin_size):
    k, n = 1, 12
    td = random_batch(np.random.default_rng(10), bin_size, k, n=n)
    td["td_error"] = torch.rand(n) + 0.1
    td["id"] = torch.arange(n)
    rb = make_rb()
    rb.append_transform(RandomSymmetry(bin_size, k, seed=0, element_key="g"))
    rb.extend(td)
    data, info = rb.sample(32, return_info=True)
    assert data.batch_size == (32,)
    assert torch.equal(data["index"], torch.as_tensor(info["index"]))
    torch.testing.assert_close(data["priority_weight"], torch.as_tensor(info["priority_weight"]))
    # the weights are those of the stored items: (p_i / p_min) ** -beta
    p = tree_priorities(rb, data["index"])
    p_min = tree_priorities(rb, torch.arange(n)).min()
    torch.testing.assert_close(data["priority_weight"], (p / p_min) ** -rb._sampler._beta)
    # and each sample is the image of the stored item it names
    assert torch.equal(data["id"], data["index"])
    assert set(data["g"].tolist()) <= set(allowed_elements(bin_size))
    stored = rb.storage[data["index"]]
    ref = apply_symmetry(stored, data["g"], bin_size=bin_size, rotations=k)
    for key in ("height_map", "buffer", "action_mask", "mcts_policy", "action", "sequence"):
        assert torch.equal(data[key], ref[key]), key
    data["td_error"] = torch.full((32,), 3.0)
    rb.update_tensordict_priority(data)


def test_random_transform_seeding_and_shape_classes():
    td = random_batch(np.random.default_rng(11), SQUARE, 0, n=64)
    a = RandomSymmetry(SQUARE, 0, generator=torch.Generator().manual_seed(3), element_key="g")
    b = RandomSymmetry(SQUARE, 0, seed=3, element_key="g")
    ga, gb = a(td)["g"], b(td)["g"]
    assert torch.equal(ga, gb) and len(ga.unique()) == 8
    rect = random_batch(np.random.default_rng(12), RECT, 1, n=16)
    t = RandomSymmetry(RECT, 1, allow_shape_change=True, seed=0, element_key="g")
    parities = set()
    for _ in range(20):
        out = t(rect)
        odd = out["g"] % 2
        assert len(odd.unique()) == 1  # one shape per batch
        parities.add(int(odd[0]))
        assert out["height_map"].shape[-2:] == ((6, 4) if odd[0] else (4, 6))
    assert parities == {0, 1}
    assert set(RandomSymmetry(RECT, 1, seed=0, element_key="g")(rect)["g"].tolist()) <= {0, 2, 4, 6}


def test_bench_runs():
    from rlpack.bench.symmetry import bench_symmetry

    res = bench_symmetry(batch=32, repeats=1)
    assert len(res) == 3 and all(t["wall_ms"] > 0 and t["cpu_ms"] >= 0 for t in res.values())


# --------------------------------------------------------------- real env
@pytest.mark.parametrize("bin_size,k", [(SQUARE, 0), (SQUARE, 1), (RECT, 1), (RECT, 5)])
def test_equivariance_through_the_env(bin_size, k):
    envs = pytest.importorskip("rlpack.envs")
    PackingEnv = getattr(envs, "PackingEnv", None)
    if PackingEnv is None:
        pytest.skip("rlpack.envs has no PackingEnv yet")
    W, L, H = bin_size
    rng = np.random.default_rng(13)
    n, b, T = 4, 2, 10
    seqs = [
        [[int(rng.integers(1, W)), int(rng.integers(1, L)), int(rng.integers(1, 3))] for _ in range(T)]
        for _ in range(n)
    ]
    env = PackingEnv(batch_size=n, bin_size=bin_size, buffer_size=b, rotations=k, sequences=seqs)
    td = env.reset()
    for _ in range(3):  # a few random steps to a reachable state where every row goes on
        stepped = env.step(env.rand_action(td.clone()))["next"].exclude("reward")
        if stepped["done"].any():
            break
        td = stepped
    assert not td["done"].any()
    td = env.rand_action(env.reset(td, set_state=True))  # rand_action samples the latest state's mask
    nxt = env.step(td.clone())["next"]
    for g in range(8):
        bg = transformed_bin_size(bin_size, g)
        swapped = [[[s[1], s[0], s[2]] for s in seq] for seq in seqs] if g % 2 else seqs
        env_g = PackingEnv(batch_size=n, bin_size=bg, buffer_size=b, rotations=k, sequences=swapped)
        img = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        restored = env_g.reset(img.clone(), set_state=True)
        assert torch.equal(restored["action_mask"], img["action_mask"]), g  # mask(g(s)) == g(mask(s))
        restored["action"] = img["action"]
        out = env_g.step(restored)["next"]
        ref = apply_symmetry(nxt, g, bin_size=bin_size, rotations=k)
        for key in ("height_map", "buffer", "action_mask", "placed_size", "placed_position", "reward",
                    "packed_volume", "cursor"):
            assert torch.equal(out[key], ref[key]), (g, key)


def test_docstring_examples():
    import doctest

    from rlpack.bench import symmetry as bench
    from rlpack.transforms import replay

    for module in (symmetry, group, sym, replay, bench):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, module.__name__


def test_expand_of_an_empty_write_is_empty():
    from rlpack.transforms import SymmetryExpand

    empty = TensorDict(height_map=torch.zeros(0, 3, 3, dtype=torch.long), batch_size=[0])
    assert SymmetryExpand((3, 3, 3), 0).inv(empty).batch_size == torch.Size([0])
