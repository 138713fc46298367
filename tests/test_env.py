"""PackingEnv: buffer slots, rotation, lookahead, conservation, resets, restored states, errors, specs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from rlpack.data import make_sequences, pad_sequences
from rlpack.envs import PackingEnv, core

STATE = ("height_map", "buffer", "buffer_index", "sequence", "cursor", "sequence_id",
         "packed_items", "packed_volume", "placed_item", "placed_size", "placed_position")
# five distinct items, for following them through the buffer
ITEMS = [[1, 1, 1], [1, 1, 2], [1, 2, 1], [2, 1, 1], [1, 1, 3]]


def act(env: PackingEnv, slot=0, o=0, x=0, y=0) -> int:
    return core.encode_action(slot, o, x, y, bin_size=env.bin_size, rotations=env.rotations)


def step(env: PackingEnv, td, *actions):
    """Step with one action per row; return the next state (as a rollout would see it)."""
    td = td.clone()
    td.set("action", torch.tensor(actions))
    return step_mdp(env.step(td), keep_other=True, exclude_reward=False)


def mask_of(env, td, row=0):
    """The action mask of one row as ``[b, k+1, W, L]``."""
    W, L, _ = env.bin_size
    return td["action_mask"][row].view(env.buffer_size, env.rotations + 1, W, L)


# ------------------------------------------------------------------ buffer slots
def test_buffer_slots_take_the_next_item_and_run_out():
    env = PackingEnv(buffer_size=2, sequences=[ITEMS])
    td = env.reset()
    assert td["buffer"][0].tolist() == ITEMS[:2]
    assert td["buffer_index"][0].tolist() == [0, 1] and int(td["cursor"][0]) == 2
    assert int(td["placed_item"][0]) == -1 and int(td["packed_items"][0]) == 0

    td = step(env, td, act(env, slot=1, x=0, y=0))  # item 1 leaves, item 2 takes slot 1
    assert td["buffer"][0].tolist() == [ITEMS[0], ITEMS[2]]
    assert td["buffer_index"][0].tolist() == [0, 2] and int(td["cursor"][0]) == 3
    assert int(td["placed_item"][0]) == 1
    assert td["placed_size"][0].tolist() == ITEMS[1] and td["placed_position"][0].tolist() == [0, 0, 0]

    td = step(env, td, act(env, slot=0, x=3, y=4))  # item 0 leaves, item 3 takes slot 0
    assert td["buffer"][0].tolist() == [ITEMS[3], ITEMS[2]] and td["buffer_index"][0].tolist() == [3, 2]
    td = step(env, td, act(env, slot=0, x=5, y=5))  # item 3; item 4 (the last) enters
    assert td["buffer"][0].tolist() == [ITEMS[4], ITEMS[2]] and int(td["cursor"][0]) == 5

    td = step(env, td, act(env, slot=0, x=5, y=5))  # item 4 lands on item 3; nothing left to enter
    assert td["placed_position"][0].tolist() == [5, 5, 1]
    assert td["buffer"][0].tolist() == [[0, 0, 0], ITEMS[2]]
    assert td["buffer_index"][0].tolist() == [-1, 2] and int(td["cursor"][0]) == 5
    assert not mask_of(env, td)[0].any()  # the empty slot has no action
    assert not td["done"].any()

    td = step(env, td, act(env, slot=1, x=8, y=8))
    assert td["buffer"][0].tolist() == [[0, 0, 0]] * 2 and td["buffer_index"][0].tolist() == [-1, -1]
    assert int(td["packed_items"][0]) == 5 and int(td["packed_volume"][0]) == 1 + 2 + 2 + 2 + 3
    assert td["done"].all() and td["terminated"].all()  # no items are left


def test_short_sequence_leaves_empty_slots_at_reset():
    env = PackingEnv(batch_size=2, buffer_size=3, sequences=[ITEMS[:2], ITEMS])
    td = env.reset()
    assert td["buffer"][0].tolist() == ITEMS[:2] + [[0, 0, 0]]
    assert td["buffer_index"][0].tolist() == [0, 1, -1] and int(td["cursor"][0]) == 2
    assert td["buffer"][1].tolist() == ITEMS[:3]


def test_done_when_nothing_fits_though_items_are_left():
    env = PackingEnv(bin_size=(2, 2, 2), sequences=[[[2, 2, 2], [1, 1, 1]]])
    td = step(env, env.reset(), act(env))
    assert td["buffer"][0].tolist() == [[1, 1, 1]]
    assert not td["action_mask"].any() and td["done"].all()


def test_reward_is_ten_times_the_volume_share():
    env = PackingEnv(bin_size=(4, 5, 6), sequences=[[[2, 3, 1]]])
    td = env.reset()
    td["action"] = torch.tensor([act(env)])
    reward = env.step(td)["next", "reward"]
    assert reward.shape == (1, 1) and reward.dtype == torch.float32
    assert torch.allclose(reward, torch.tensor([[10 * 6 / 120]]))


# ---------------------------------------------------------------------- rotation
def test_rotation_k1_places_l_w_h():
    env = PackingEnv(bin_size=(6, 6, 6), rotations=1, sequences=[[[2, 3, 1]], [[2, 3, 1]]], batch_size=2)
    td = step(env, env.reset(), act(env, o=1, x=1, y=2), act(env, o=0, x=1, y=2))
    assert td["placed_size"].tolist() == [[3, 2, 1], [2, 3, 1]]
    expected = torch.zeros(2, 6, 6, dtype=torch.long)
    expected[0, 1:4, 2:4] = 1
    expected[1, 1:3, 2:5] = 1
    assert torch.equal(td["height_map"], expected)


def test_rotation_mask_per_orientation_in_a_rectangular_bin():
    env = PackingEnv(bin_size=(3, 5, 4), rotations=1, sequences=[[[2, 4, 1]]])
    m = mask_of(env, env.reset())
    assert m[0, 0].nonzero().tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]  # (2, 4) fits 2 x 2 ways
    assert not m[0, 1].any()  # (4, 2) is wider than the bin


def test_rotation_k5_uses_the_documented_order():
    env = PackingEnv(bin_size=(6, 6, 6), rotations=5, sequences=[[[2, 3, 4]]])
    for o, size in enumerate(core.orient(torch.tensor([2, 3, 4]), 5).tolist()):
        td = step(env, env.reset(), act(env, o=o))
        assert td["placed_size"][0].tolist() == size
        assert int(td["height_map"][0].sum()) == size[0] * size[1] * size[2]


def test_size_is_read_from_the_state_buffer():
    """A planner may hand the env an edited (e.g. rotated) state: the buffer decides the size."""
    env = PackingEnv(buffer_size=2, sequences=[[[2, 3, 2]] + ITEMS[1:]])
    td = env.reset()
    td["buffer"][0, 0] = torch.tensor([3, 2, 2])  # the first item, turned
    td = env.reset(td, set_state=True)  # recompute the mask for the edited buffer
    td = step(env, td, act(env, slot=0))
    assert td["placed_size"][0].tolist() == [3, 2, 2]
    assert int(td["packed_volume"][0]) == 12


# --------------------------------------------------------------------- lookahead
def test_lookahead_shows_the_next_items_and_is_not_selectable(ref):
    seq = [[1, 1, k] for k in range(1, 8)]  # 7 distinct items
    env = PackingEnv(buffer_size=2, lookahead=3, sequences=[seq])
    assert env.num_actions == 2 * 10 * 10  # only buffer slots have actions
    td = env.reset()
    assert td["lookahead"][0].tolist() == seq[2:5]
    expected = [seq[3:6], seq[4:7], seq[5:7] + [[0, 0, 0]], seq[6:7] + [[0, 0, 0]] * 2, [[0, 0, 0]] * 3]
    for i, want in enumerate(expected):
        td = step(env, td, act(env, slot=0, x=i, y=0))
        assert td["lookahead"][0].tolist() == want
        assert td["action_mask"].shape == (1, env.num_actions)
        sizes = core.orient(td["buffer"][0], 0).flatten(0, 1)
        assert torch.equal(td["action_mask"][0], ref.mask(td["height_map"][0], sizes, 10, "paper").flatten())


# ------------------------------------------------------ whole rollouts, replayed
def check_transition(env, prev, action, nxt, reward, ref, full_mask: bool):
    """Replay each row's step on the previous state with the per-cell reference."""
    W, L, H = env.bin_size
    k = env.rotations
    T = prev["sequence"].shape[1]
    for r in range(env.batch_size[0]):
        if prev["done"][r]:  # a done row is a no-op
            assert all(torch.equal(prev[key][r], nxt[key][r]) for key in STATE)
            assert reward[r] == 0 and nxt["done"][r]
            continue
        a = int(action[r])
        assert prev["action_mask"][r, a]
        slot, o, x, y = core.decode_action(a, bin_size=env.bin_size, rotations=k)
        item = prev["buffer"][r, slot]
        size = core.orient(item, k)[o].tolist()
        assert ref.feasible(prev["height_map"][r].tolist(), size, H, x, y, env.rules)
        want_hm, z = ref.place(prev["height_map"][r], size, x, y)
        assert nxt["height_map"][r].tolist() == want_hm
        assert nxt["placed_size"][r].tolist() == size and nxt["placed_position"][r].tolist() == [x, y, z]
        index = int(prev["buffer_index"][r, slot])
        assert int(nxt["placed_item"][r]) == index
        assert torch.equal(prev["sequence"][r, index], item)
        cursor = int(prev["cursor"][r])
        if cursor < T and prev["sequence"][r, cursor].any():
            assert torch.equal(nxt["buffer"][r, slot], prev["sequence"][r, cursor])
            assert int(nxt["buffer_index"][r, slot]) == cursor and int(nxt["cursor"][r]) == cursor + 1
        else:
            assert not nxt["buffer"][r, slot].any() and int(nxt["buffer_index"][r, slot]) == -1
            assert int(nxt["cursor"][r]) == cursor
        others = [s for s in range(env.buffer_size) if s != slot]
        assert torch.equal(nxt["buffer"][r, others], prev["buffer"][r, others])
        volume = size[0] * size[1] * size[2]
        assert abs(float(reward[r]) * W * L * H / 10 - volume) < 1e-4
        assert int(nxt["packed_items"][r]) == int(prev["packed_items"][r]) + 1
        assert int(nxt["packed_volume"][r]) == int(prev["packed_volume"][r]) + volume
        assert bool(nxt["done"][r]) == (not nxt["action_mask"][r].any())
        if full_mask:
            sizes = core.orient(nxt["buffer"][r], k).flatten(0, 1)
            want = ref.mask(nxt["height_map"][r], sizes, H, env.rules).flatten()
            assert torch.equal(nxt["action_mask"][r], want)


def two_corners(supported, area, corners):
    """A custom rule: over half supported with at least 2 corners."""
    return (2 * supported > area) & (corners >= 2)


ROLLOUT_CONFIGS = [
    (dict(batch_size=3, generator="rs", seed=1), False),
    (dict(batch_size=3, buffer_size=3, rotations=1, lookahead=2, rules="zhao2021", generator="cut2",
          seed=2), False),
    (dict(batch_size=2, bin_size=(6, 8, 5), buffer_size=2, rotations=5, rules="full", generator="rs",
          size_range=(1, 4), sequence_length=40, seed=3), True),
    (dict(batch_size=2, bin_size=(7, 5, 6), buffer_size=2, rotations=1, rules=two_corners,
          generator="cut1", size_range=(2, 3), backend="torch", seed=4), True),
]


def first_feasible(td):
    """A dense, deterministic policy (lowest slot, orientation, x, y): longer episodes, taller stacks."""
    return td.set("action", td["action_mask"].float().argmax(-1))


@pytest.mark.parametrize("policy", ["random", "first"])
@pytest.mark.parametrize("kwargs, full_mask", ROLLOUT_CONFIGS,
                         ids=["b1k0-rs", "b3k1n2-cut2-zhao", "b2k5-rect-full", "b2k1-callable-torch"])
def test_rollouts_conserve_volume_and_obey_the_rules(kwargs, full_mask, policy, ref):
    env = PackingEnv(**kwargs)
    W, L, H = env.bin_size
    N = env.batch_size[0]
    td = env.reset()
    total_reward = torch.zeros(N)
    placed_volume = torch.zeros(N, dtype=torch.long)
    placed = [[] for _ in range(N)]
    for _ in range(500):
        if td["done"].all():
            break
        prev = td.clone()
        choose = env.rand_action if policy == "random" else first_feasible
        out = env.step(choose(td.clone()))
        nxt, reward = out["next"], out["next", "reward"].squeeze(-1)
        check_transition(env, prev, out["action"], nxt, reward, ref, full_mask)
        for r in range(N):
            if not prev["done"][r]:
                placed[r].append(int(nxt["placed_item"][r]))
                placed_volume[r] += int(nxt["placed_size"][r].prod())
        total_reward += reward
        td = step_mdp(out)
    assert td["done"].all()
    packed = td["packed_volume"]
    assert torch.equal(packed, placed_volume)
    assert torch.allclose(total_reward * W * L * H / 10, packed.float(), atol=1e-3)
    heights = td["height_map"].flatten(1).sum(1)
    assert (heights >= packed).all() and td["height_map"].max() <= H
    if env.rules == "full":  # full support leaves no gaps under items
        assert torch.equal(heights, packed)
    for r in range(N):
        seq = td["sequence"][r]
        assert len(set(placed[r])) == len(placed[r]) == int(td["packed_items"][r])
        left = int(td["buffer"][r].any(-1).sum()) + int(seq[int(td["cursor"][r]):].any(-1).sum())
        assert len(placed[r]) + left == int(seq.any(-1).sum())  # every item placed, buffered or waiting
        # it ended because the buffer is empty or nothing in it fits anywhere
        sizes = core.orient(td["buffer"][r], env.rotations).flatten(0, 1)
        assert not ref.mask(td["height_map"][r], sizes, H, env.rules).any()


def test_rand_action_samples_only_feasible_actions():
    env = PackingEnv(batch_size=4, buffer_size=2, rotations=1, generator="rs", seed=5)
    td = env.reset()
    for _ in range(5):
        td = step_mdp(env.step(env.rand_action(td)))
    seen = set()
    for _ in range(200):
        a = env.rand_action(td.clone())["action"]
        live = ~td["done"].squeeze(-1)
        assert td["action_mask"].gather(1, a[:, None]).squeeze(1)[live].all()
        seen.add(tuple(a.tolist()))
    assert len(seen) > 100  # it samples, not a fixed choice


# ------------------------------------------------------------------------ resets
def test_partial_reset_takes_the_next_unused_sequence_and_wraps():
    seqs = [[[s + 1, 1, 1]] * 3 for s in range(5)]  # sequence s is recognisable by its width
    env = PackingEnv(batch_size=2, sequences=seqs)
    td = env.reset()
    assert td["sequence_id"].tolist() == [0, 1]
    td = step(env, td, act(env), act(env))
    kept = td[0].clone()

    td["_reset"] = torch.tensor([[False], [True]])
    td = env.reset(td)
    assert td["sequence_id"].tolist() == [0, 2] and int(td["buffer"][1, 0, 0]) == 3
    assert all(torch.equal(td[0][key], kept[key]) for key in STATE)  # the other row is kept
    assert not td["height_map"][1].any() and int(td["packed_items"][1]) == 0
    assert not td["done"].any()

    for reset, want in (([True, False], [3, 2]), ([True, True], [4, 0]), ([False, True], [4, 1])):
        td["_reset"] = torch.tensor(reset)[:, None]
        td = env.reset(td)
        assert td["sequence_id"].tolist() == want  # 5 sequences: the file wraps around
        assert td["buffer"][:, 0, 0].tolist() == [s + 1 for s in want]


def test_generator_rows_get_consecutive_sequences():
    env = PackingEnv(batch_size=2, generator="cut1", seed=3, size_range=(2, 5))
    want = pad_sequences(make_sequences("cut1", 3, seed=3), length=env.source.max_length)
    td = env.reset()
    assert torch.equal(td["sequence"], want[:2])
    td["_reset"] = torch.tensor([[True], [False]])
    td = env.reset(td)
    assert td["sequence_id"].tolist() == [2, 1] and torch.equal(td["sequence"][0], want[2])


def test_reset_with_no_row_selected_keeps_everything():
    env = PackingEnv(batch_size=2, generator="rs")
    td = env.reset()
    before = td.clone()
    td["_reset"] = torch.zeros(2, 1, dtype=torch.bool)
    td = env.reset(td)
    assert all(torch.equal(td[key], before[key]) for key in STATE)


def test_rollout_auto_resets_with_fresh_sequences():
    env = PackingEnv(batch_size=3, generator="rs", sequence_length=4, seed=6)
    roll = env.rollout(30, break_when_any_done=False)
    assert roll.shape == (3, 30)
    ids = roll["sequence_id"]
    owner = {}
    for r in range(3):
        for t in range(30):
            owner.setdefault(int(ids[r, t]), r)
            assert owner[int(ids[r, t])] == r  # no sequence is given to two rows
            if t and ids[r, t] != ids[r, t - 1]:
                assert roll["next", "done"][r, t - 1] and not roll["height_map"][r, t].any()
    assert sorted(owner) == list(range(len(owner)))  # consecutive ids, none skipped


def test_stepping_a_done_row_is_a_no_op():
    env = PackingEnv(batch_size=2, bin_size=(2, 2, 2), sequences=[[[2, 2, 2], [1, 1, 1]], ITEMS[:4]])
    td = step(env, env.reset(), act(env), act(env))
    assert td["done"].tolist() == [[True], [False]]
    before = td.clone()
    out = env.step(td.set("action", torch.tensor([-7, act(env, x=1, y=1)])))  # row 0's action is ignored
    nxt = out["next"]
    assert all(torch.equal(nxt[key][0], before[key][0]) for key in STATE)
    assert nxt["reward"][0].item() == 0 and nxt["done"][0] and nxt["terminated"][0]
    assert int(nxt["packed_items"][1]) == 2


def test_restored_state_steps_like_the_original():
    kwargs = dict(batch_size=3, buffer_size=3, rotations=1, lookahead=2, generator="rs", seed=7)
    env, other = PackingEnv(**kwargs), PackingEnv(**{**kwargs, "seed": 99})
    td = env.reset()
    for _ in range(6):
        td = step_mdp(env.step(env.rand_action(td)))
    saved = td.clone()
    restored = other.reset(saved.clone(), set_state=True)
    for key in STATE + ("action_mask", "lookahead", "done"):
        assert torch.equal(restored[key], saved[key]), key
    action = env.rand_action(td.clone())["action"]
    a = env.step(saved.clone().set("action", action))["next"]
    b = other.step(restored.clone().set("action", action))["next"]
    c = env.step(saved.clone().set("action", action))["next"]  # stepping is pure: same again
    for key in STATE + ("action_mask", "lookahead", "reward", "done"):
        assert torch.equal(a[key], b[key]) and torch.equal(a[key], c[key]), key


def test_set_state_needs_the_state_keys():
    env = PackingEnv()
    td = env.reset().exclude("cursor")
    with pytest.raises(ValueError, match="cursor"):
        env.reset(td, set_state=True)


# ------------------------------------------------------------------------ errors
def test_infeasible_action_raises_naming_row_and_action():
    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), sequences=[[[3, 3, 3]]] * 2)
    td = env.reset()
    bad = act(env, x=2, y=0)  # 3 wide at x=2 crosses the wall
    assert not td["action_mask"][1, bad]
    with pytest.raises(ValueError, match=rf"action {bad} in batch row 1"):
        env.step(td.clone().set("action", torch.tensor([0, bad])))
    for out_of_range in (-1, env.num_actions):
        with pytest.raises(ValueError, match=rf"action {out_of_range} in batch row 0"):
            env.step(td.clone().set("action", torch.tensor([out_of_range, 0])))


def test_invalid_action_terminate_ends_only_that_row():
    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), sequences=[[[3, 3, 3]]] * 2,
                     invalid_action="terminate")
    td = env.reset()
    nxt = env.step(td.clone().set("action", torch.tensor([0, act(env, x=2)])))["next"]
    assert nxt["done"][1] and nxt["terminated"][1]
    assert nxt["reward"][1].item() == 0 and not nxt["height_map"][1].any()
    assert int(nxt["packed_items"][1]) == 0 and torch.equal(nxt["buffer"][1], td["buffer"][1])
    assert int(nxt["packed_items"][0]) == 1 and nxt["reward"][0].item() > 0


@pytest.mark.parametrize("sequences, match", [
    ([[[11, 2, 2]]], "exceeds the bin"),
    ([[[2, 2, 2], [2, 11, 2]]], "exceeds the bin"),
    ([[[2, 2, 11]]], "exceeds the bin"),
    ([[[0, 2, 2]]], "not positive"),
    ([[[2, -1, 2]]], "not positive"),
    (torch.tensor([[[2, 2, 2], [2, 2, -3]]]), "not positive"),
])
def test_bad_items_refused_at_load(sequences, match):
    with pytest.raises(ValueError, match=match):
        PackingEnv(sequences=sequences)


def test_bad_files_refused_at_load(tmp_path):
    path = tmp_path / "items.json"
    path.write_text(json.dumps([[[2, 2, 2], [3, 12, 1]]]))
    with pytest.raises(ValueError, match="exceeds the bin"):
        PackingEnv(sequences=path)
    path.write_text("not json")
    with pytest.raises(ValueError, match="JSON"):
        PackingEnv(sequences=str(path))
    path.write_text(json.dumps([[[2, 2, 2], [10, 10, 10]]]))  # in a user's file a bin-sized item is an item
    assert PackingEnv(sequences=path).reset()["sequence"][0].tolist() == [[2, 2, 2], [10, 10, 10]]
    zhao_copy = tmp_path / "cut_2.json"  # in Zhao's files it is their end marker
    zhao_copy.write_text(json.dumps([[[2, 2, 2], [10, 10, 10]]]))
    assert PackingEnv(sequences=zhao_copy).reset()["sequence"][0].tolist() == [[2, 2, 2]]


@pytest.mark.parametrize("kwargs, match", [
    (dict(batch_size=0), "batch_size"),
    (dict(bin_size=(0, 10, 10)), "bin_size"),
    (dict(bin_size=(10, 10)), "bin_size"),
    (dict(buffer_size=0), "buffer_size"),
    (dict(rotations=2), "rotations"),
    (dict(lookahead=-1), "lookahead"),
    (dict(rules="nope"), "support rule"),
    (dict(invalid_action="ignore"), "invalid_action"),
    (dict(generator="nope"), "generator"),
    (dict(sequences=[[[1, 1, 1]]], generator="rs"), "either sequences or generator"),
    (dict(generator="rs", size_range=(0, 3)), "size_range"),
    (dict(backend="bad"), "backend"),
])
def test_bad_config_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PackingEnv(**kwargs)


# ------------------------------------------------------------------ TorchRL API
SPEC_CONFIGS = {
    "default": dict(),
    "b3k1n2-cut2": dict(batch_size=3, buffer_size=3, rotations=1, lookahead=2, generator="cut2"),
    "rect-b2k5-zhao": dict(batch_size=2, bin_size=(6, 8, 5), buffer_size=2, rotations=5,
                           rules="zhao2021", size_range=(1, 4), sequence_length=30),
    "rect-full-list": dict(batch_size=2, bin_size=(5, 7, 9), rules="full",
                           sequences=[ITEMS, ITEMS[:2], [[5, 7, 9]]]),
    "callable-torch": dict(batch_size=2, rules=two_corners, backend="torch", lookahead=1),
}


@pytest.mark.parametrize("name", SPEC_CONFIGS)
def test_check_env_specs_and_rollout(name):
    env = PackingEnv(**SPEC_CONFIGS[name])
    check_env_specs(env)
    N = env.batch_size[0]
    roll = env.rollout(300, break_when_all_done=True)
    assert roll["next", "done"][:, -1].all()
    assert roll["height_map"].shape[-2:] == env.bin_size[:2]
    assert roll["action_mask"].shape[::2] == (N, env.num_actions)
    assert set(STATE) <= set(env.observation_spec.keys())  # the state keys are in the specs
    if env.lookahead:
        assert roll["lookahead"].shape[-2:] == (env.lookahead, 3)
    td = env.reset()
    nxt = step_mdp(env.step(env.rand_action(td)))
    assert env.observation_spec.is_in(nxt.select(*env.observation_spec.keys()))


def test_render_rgb_frame_and_pixel_transform():
    from torchrl.envs import TransformedEnv
    from torchrl.record import PixelRenderTransform

    env = PackingEnv(batch_size=2, generator="cut1")
    env.rollout(5)
    frame = env.render(row=1)
    assert frame.shape == (480, 480, 3) and frame.dtype.name == "uint8"
    assert frame.std() > 0  # not a blank canvas
    with pytest.raises(ValueError, match="row"):
        env.render(row=2)
    video_env = TransformedEnv(PackingEnv(batch_size=1, generator="cut1"),
                               PixelRenderTransform(pass_tensordict=True))
    assert "pixels" in video_env.rollout(2).keys()


# ------------------------------------------------ the action spec's mask, TorchRL wrappers
def test_action_spec_mask_follows_action_mask():
    from rlpack.envs.packing import spec_mask

    env = PackingEnv(batch_size=3, bin_size=(4, 4, 4), buffer_size=2, size_range=(2, 3))
    td = env.reset()
    spec = env.full_action_spec["action"]
    for _ in range(40):
        assert torch.equal(spec.mask, spec_mask(td["action_mask"]))
        td = env.rand_action(td)
        live = ~td["done"].squeeze(-1)
        assert td["action_mask"].gather(1, td["action"][:, None]).squeeze(1)[live].all()
        td, td_next = env.step_and_maybe_reset(td)  # automatic partial resets included
        td = td_next
    assert spec_mask(torch.zeros(1, 3, dtype=torch.bool)).all()  # finished rows: anything goes


@pytest.mark.parametrize("wrap", ["plain", "action_mask", "serial", "parallel"])
def test_torchrl_wrappers_pass_check_env_specs_and_sample_feasible_actions(wrap):
    from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from rlpack.envs import ActionMask

    def make(batch=1):
        return PackingEnv(batch_size=batch, bin_size=(4, 4, 4), buffer_size=2, size_range=(2, 3))

    env = {"plain": lambda: make(3),
           "action_mask": lambda: TransformedEnv(make(3), ActionMask()),
           "serial": lambda: TransformedEnv(SerialEnv(2, make), ActionMask()),
           "parallel": lambda: TransformedEnv(ParallelEnv(2, make), ActionMask())}[wrap]()
    try:
        check_env_specs(env)
        td = env.rollout(60, break_when_any_done=False)  # many automatic resets on a 4x4x4 bin
        assert td["next", "done"].any()
        assert td["action_mask"].gather(-1, td["action"].unsqueeze(-1)).all()
    finally:
        env.close()


def test_any_transformed_env_samples_feasible_actions():
    """A TransformedEnv samples from its clone of the action spec; the clone shares the mask."""
    from torchrl.envs import Compose, StepCounter, TransformedEnv

    env = TransformedEnv(PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(2, 3)),
                         Compose(StepCounter()))
    td = env.rollout(60, break_when_any_done=False)
    assert td["next", "done"].any()
    assert td["action_mask"].gather(-1, td["action"].unsqueeze(-1)).all()
    assert torch.equal(env.full_action_spec["action"].mask, env.base_env.full_action_spec["action"].mask)


def test_torchrl_action_mask_transform_works_on_the_env():
    from torchrl.envs import TransformedEnv
    from torchrl.envs.transforms import ActionMask as TorchRLActionMask

    env = TransformedEnv(PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(2, 3)),
                         TorchRLActionMask())
    td = env.rollout(60, break_when_any_done=False)
    assert td["action_mask"].gather(-1, td["action"].unsqueeze(-1)).all()


# ------------------------------------------------------------- careless inputs
def test_one_sequence_given_as_a_2d_list_or_tensor_is_one_sequence():
    items = [[2, 2, 2], [3, 3, 3], [1, 2, 3]]
    for given in (items, torch.tensor(items), np.array(items)):
        env = PackingEnv(sequences=given)
        assert len(env.source) == 1 and env.reset()["sequence"][0].tolist() == items
    two = PackingEnv(sequences=[items, items[:1]])
    assert len(two.source) == 2
    with pytest.raises(ValueError, match="one item"):
        PackingEnv(sequences=[2, 2, 2])


@pytest.mark.parametrize("sequences, match", [
    ([[[2.5, 2, 2]]], r"sequence 0 item 0: size \[2.5, 2, 2\] is not a whole number"),
    ([[[2, 2, 2]], [[1, 1, 1], [3.9, 1, 1]]], r"sequence 1 item 1: .* not a whole number"),
    (torch.tensor([[[2.0, 2, 2], [2.5, 1, 1]]]), r"sequence 0 item 1: .* not a whole number"),
    (torch.tensor([[2.0, 2, 2], [float("nan"), 1, 1]]), r"sequence 0 item 1: size \[nan"),
    ([[[float("inf"), 2, 2]]], r"sequence 0 item 0: size \[inf"),
    ([[[True, 2, 2]]], "booleans"),
    ([], "sequences is empty"),
    (torch.zeros(0, 5, 3, dtype=torch.long), "sequences is empty"),
])
def test_bad_sizes_and_empty_sequences_are_refused(sequences, match):
    with pytest.raises(ValueError, match=match):
        PackingEnv(sequences=sequences)


def test_whole_float_sizes_are_read_as_ints():
    env = PackingEnv(sequences=torch.tensor([[[2.0, 3.0, 4.0]]]))
    assert env.reset()["sequence"].dtype == torch.long and env.source.data[0, 0].tolist() == [2, 3, 4]


def test_empty_sequence_file_is_refused(tmp_path):
    path = tmp_path / "none.json"
    path.write_text("[]")
    with pytest.raises(ValueError, match="no sequences"):
        PackingEnv(sequences=path)


def test_step_needs_an_integer_action():
    env = PackingEnv(batch_size=2)
    td = env.reset()
    with pytest.raises(ValueError, match="'action' entry"):
        env.step(td.clone())
    for bad in (torch.tensor([0.0, 1.0]), torch.tensor([True, False])):
        with pytest.raises(ValueError, match="integer tensor"):
            env.step(td.clone().set("action", bad))
    env.step(td.clone().set("action", torch.tensor([0, 0], dtype=torch.int32)))  # any int dtype


def test_restoring_a_bad_state_is_refused():
    env = PackingEnv(batch_size=2, buffer_size=2, generator="rs", seed=0)
    good = env.reset()
    env.reset(good.clone(), set_state=True)  # fine

    def broken(key, row, value):
        td = good.clone()
        td[key][row] = value
        return td

    T = good["sequence"].shape[1]
    cases = [
        (broken("cursor", 1, T + 1), rf"cursor outside 0..{T} .* row 1"),
        (broken("cursor", 0, -1), "cursor outside"),
        (broken("buffer_index", 1, torch.tensor([0, T])), r"buffer_index outside -1.* row 1"),
        (broken("buffer_index", 0, torch.tensor([0, 5])), "at or after the cursor"),
        (broken("buffer", 0, torch.tensor([[9, 9, 9], [9, 9, 9]])), "buffer does not hold the sequence"),
        (broken("height_map", 0, 11), "height_map outside"),
        (good.clone().set("buffer", good["buffer"][:, :1].clone()), "buffer has shape"),
    ]
    for td, match in cases:
        with pytest.raises(ValueError, match="reset\\(set_state=True\\): .*" + match):
            env.reset(td, set_state=True)
