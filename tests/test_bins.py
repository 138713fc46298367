"""Tests of bins larger than 10x10 (issue 18): 20x20x20, a rectangular bin, 100x100x100.

Masks on hand-made height maps and against the per-cell reference on reachable
height maps; the O(W*L) window kernels equal the direct ones; full episodes whose
placements replay valid; the planner, the symmetry transforms and the viewers at
these sizes; generators scaled to the bin (and the 10x10 sequences unchanged).
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from rlpack.data import make_sequences, resolve_size_range
from rlpack.envs import PackingEnv, core
from rlpack.envs.window import window_max_count
from rlpack.evaluation import evaluate, load_dataset, replay_episode
from rlpack.policies import make_policy
from rlpack.transforms import apply_symmetry
from rlpack.transforms.group import allowed_elements, transformed_bin_size

SQUARE = (20, 20, 20)
RECT = (13, 27, 17)  # W != L, odd sides, H between them


def reachable_states(bin_size, rotations=0, buffer_size=1, rows=3, steps=(3, 8), seed=0):
    """Env states after random feasible steps (height maps that an episode reaches)."""
    env = PackingEnv(batch_size=rows, bin_size=bin_size, buffer_size=buffer_size, rotations=rotations,
                     generator="cut2", seed=seed)
    policy = make_policy("random", env, seed=seed)
    rollout = env.rollout(max(steps) + 1, policy, break_when_any_done=False)
    return [rollout[:, t] for t in steps if t < rollout.shape[1]], env


# ------------------------------------------------------------------- the window
def test_window_max_count_equals_reading_every_cell():
    rng = np.random.default_rng(0)
    for _ in range(200):
        W, L = rng.integers(1, 25, 2)
        hm = rng.integers(0, 4, (W, L))  # few levels: many ties in the counts
        w, l = rng.integers(1, W + 1), rng.integers(1, L + 1)
        top, count = window_max_count(hm, w, l)
        for x in range(W - w + 1):
            for y in range(L - l + 1):
                patch = hm[x:x + w, y:y + l]
                assert top[x, y] == patch.max()
                assert count[x, y] == (patch == patch.max()).sum()


def test_window_refuses_an_empty_or_oversized_window():
    with pytest.raises(ValueError, match="inside the 3x4 map"):
        window_max_count(np.zeros((3, 4), dtype=np.int64), 4, 1)


@pytest.mark.parametrize("bin_size", [SQUARE, RECT, (10, 10, 10)])
@pytest.mark.parametrize("rule", ["paper", "zhao2021", "full"])
def test_window_kernels_equal_direct_and_torch(bin_size, rule):
    W, L, H = bin_size
    states, _ = reachable_states(bin_size, rotations=1, buffer_size=3, rows=4)
    hm = torch.cat([s["height_map"] for s in states])
    g = torch.Generator().manual_seed(1)
    sizes = torch.stack([torch.randint(0, W + 2, (len(hm), 6), generator=g),
                         torch.randint(0, L + 2, (len(hm), 6), generator=g),
                         torch.randint(1, H + 1, (len(hm), 6), generator=g)], -1)
    direct = core.feasible_mask(hm, sizes, H, rule, "numba", "cells")
    assert torch.equal(core.feasible_mask(hm, sizes, H, rule, "numba", "window"), direct)
    assert torch.equal(core.feasible_mask(hm, sizes, H, rule, "torch"), direct)
    stats = [core.placement_stats(hm, sizes, H, "numba", m) for m in ("cells", "window")]
    for a, b, c in zip(*stats, core.placement_stats(hm, sizes, H, "torch")):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_method_is_checked():
    with pytest.raises(ValueError, match="method must be"):
        core.feasible_mask(torch.zeros(1, 4, 4, dtype=torch.long), torch.tensor([[[5, 5, 1]]]), 4,
                           backend="numba", method="sat")


# ------------------------------------------------------------- hand-made masks
@pytest.mark.parametrize("method", ["cells", "window"])
def test_hand_made_20x20_masks(method):
    hm = torch.zeros(1, 20, 20, dtype=torch.long)
    hm[0, :10, :10] = 5  # a 10x10 plateau of height 5 in the corner
    item = torch.tensor([[[10, 10, 3]]])
    mask = core.feasible_mask(hm, item, 20, "paper", "numba", method)[0, 0]
    assert mask[0, 0]  # exactly on the plateau
    assert not mask[1:10, 0].any()  # overhanging: 2 corners, < 95% supported
    assert mask[10, 0] and mask[10, 10] and mask[0, 10]  # on the floor beside it
    assert not mask[11:, :].any() and not mask[:, 11:].any()  # past the walls
    # 4 corners on the plateau and 90% supported: stable (> 60% with 4 corners)
    hm[0, 4, 4] = 0
    assert core.feasible_mask(hm, item, 20, "paper", "numba", method)[0, 0, 0, 0]
    hm[0, :10, :10] = 18  # 18 + 3 > 20: under the ceiling nowhere on the plateau
    assert not core.feasible_mask(hm, item, 20, "paper", "numba", method)[0, 0, 0, 0]


@pytest.mark.parametrize("method", ["cells", "window"])
def test_hand_made_rectangular_masks(method):
    W, L, H = RECT
    hm = torch.zeros(1, W, L, dtype=torch.long)
    hm[0, :, 20:] = 7  # a step along y
    sizes = torch.tensor([[[W, 7, 2], [W, 8, 2], [6, 20, 2]]])
    mask = core.feasible_mask(hm, sizes, H, "paper", "numba", method)[0]
    # on the floor (y + 7 <= 20) or exactly on the step; straddling it: 2 corners up, < 95%
    assert mask[0].nonzero().tolist() == [[0, y] for y in list(range(14)) + [20]]
    # 8 long: at y=19, 7/8 on the step with 2 corners is not enough; y=20 passes the wall
    assert mask[1].nonzero().tolist() == [[0, y] for y in range(13)]
    assert mask[2].nonzero().tolist() == [[x, 0] for x in range(W - 6 + 1)]


@pytest.mark.parametrize("bin_size,k", [(SQUARE, 1), (RECT, 1), (SQUARE, 5)])
def test_env_masks_equal_the_reference_on_reachable_maps(bin_size, k, ref):
    states, env = reachable_states(bin_size, rotations=k, buffer_size=2, rows=2, steps=(2, 6))
    for td in states:
        sizes = core.orient(td["buffer"], k).flatten(1, 2)
        for n in range(td.shape[0]):
            expected = ref.mask(td["height_map"][n], sizes[n], bin_size[2], "paper")
            assert torch.equal(td["action_mask"][n], expected.flatten())


# -------------------------------------------------------------------- episodes
@pytest.mark.parametrize("bin_size", [SQUARE, RECT])
@pytest.mark.parametrize("policy,b,k", [("first-fit", 1, 0), ("best", 3, 1), ("onlinebph", 3, 1)])
def test_episodes_replay_valid(bin_size, policy, b, k):
    data = load_dataset("cut2", num=3, bin_size=bin_size)
    result = evaluate(policy, data, bin_size=bin_size, buffer_size=b, rotations=k)
    for record in result.episodes:
        assert record["packed_items"] > 0
        replayed = replay_episode(record, backend="numba")
        assert replayed["packed_items"] == record["packed_items"]
        assert replayed["utilization"] == pytest.approx(record["utilization"])


def test_a_100x100_episode_completes_and_replays_valid():
    bin_size = (100, 100, 100)
    data = load_dataset("cut1", num=1, bin_size=bin_size)
    result = evaluate("first-fit", data, bin_size=bin_size, buffer_size=3, rotations=1)
    record = result.episodes[0]
    assert record["packed_items"] > 5 and 0.3 < record["utilization"] <= 1
    replayed = replay_episode(record, backend="numba")
    assert replayed["packed_items"] == record["packed_items"]
    assert replayed["utilization"] == pytest.approx(record["utilization"])
    assert max(max(row) for row in replayed["height_map"]) <= 100


@pytest.mark.parametrize("bin_size", [SQUARE, RECT])
def test_planner_acts_feasibly(bin_size):
    env = PackingEnv(batch_size=2, bin_size=bin_size, buffer_size=2, rotations=1, generator="cut1")
    planner = make_policy("mcts", env, simulations=8)
    td = env.reset()
    for _ in range(3):
        td = planner(td)
        assert td["action_mask"].gather(1, td["action"][:, None]).all()
        td = env.step(td)["next"]


# --------------------------------------------------------------- symmetry, viz
@pytest.mark.parametrize("bin_size", [SQUARE, RECT])
def test_symmetry_maps_masks_to_masks(bin_size):
    k = 1
    states, env = reachable_states(bin_size, rotations=k, buffer_size=2, rows=2, steps=(4,))
    td = states[0]
    for g in allowed_elements(bin_size) if bin_size[0] != bin_size[1] else range(8):
        bg = transformed_bin_size(bin_size, g)
        img = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        sizes = core.orient(img["buffer"], k).flatten(1, 2)
        mask = core.feasible_mask(img["height_map"], sizes, bg[2], "paper").flatten(1)
        assert torch.equal(img["action_mask"], mask)
    for g in range(8):  # odd elements turn a W x L bin into L x W
        img = apply_symmetry(td, g, bin_size=bin_size, rotations=k)
        assert tuple(img["height_map"].shape[1:]) == transformed_bin_size(bin_size, g)[:2]


def test_viewers_draw_a_large_bin(tmp_path):
    from rlpack.viz import render_rgb

    data = load_dataset("cut2", num=1, bin_size=RECT)
    record = evaluate("first-fit", data, bin_size=RECT).episodes[0]
    boxes = ([p["size"] for p in record["placements"]], [p["position"] for p in record["placements"]])
    frame = render_rgb(boxes, bin_size=RECT, width=160, height=120)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 0


# ------------------------------------------------------------------ generators
def _digest(seqs) -> str:
    return hashlib.sha256(b"".join(s.numpy().tobytes() for s in seqs)).hexdigest()[:16]


def test_10x10_defaults_give_the_same_sequences_as_before():
    """Committed results depend on these: the scaled default is (2, 5) at 10."""
    assert resolve_size_range(None, (10, 10, 10)) == (2, 5)
    pinned = {"rs": "55e84c43b9adfd49", "cut1": "61b095855e3dd1a9", "cut2": "58428c71ae9077d8"}
    for name, digest in pinned.items():
        assert _digest(make_sequences(name, 50, seed=0)) == digest
        assert _digest(make_sequences(name, 50, seed=0, size_range=(2, 5))) == digest


@pytest.mark.parametrize("bin_size,expected", [((20, 20, 20), (4, 10)), ((32, 32, 32), (6, 16)),
                                               ((100, 100, 100), (20, 50)), (RECT, (3, 7))])
def test_default_sides_scale_with_the_bin(bin_size, expected):
    assert resolve_size_range(None, bin_size) == expected
    for name in ("cut1", "cut2"):
        for seq in make_sequences(name, 3, bin_size=bin_size):
            assert int(seq.prod(-1).sum()) == bin_size[0] * bin_size[1] * bin_size[2]
            assert expected[0] <= int(seq.min()) and int(seq.max()) <= expected[1]
    env = PackingEnv(bin_size=bin_size, generator="rs")
    assert env.source.kwargs["size_range"] == expected


def test_size_range_as_fraction_or_cells():
    assert resolve_size_range((0.1, 0.25), (60, 40, 50)) == (4, 10)
    assert resolve_size_range((3, 7), (60, 40, 50)) == (3, 7)
    assert resolve_size_range((0.01, 0.5), (20, 20, 20)) == (1, 10)  # at least one cell
    with pytest.raises(ValueError, match="mixes"):
        resolve_size_range((2, 0.5), (20, 20, 20))
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        resolve_size_range((0.2, 1.5), (20, 20, 20))


# --------------------------------------------------------------------- results
def test_bins_results_rows_render_in_their_own_section(tmp_path):
    import runpy

    root = __import__("pathlib").Path(__file__).resolve().parents[1] / "recipes"
    ns = runpy.run_path(str(root / "bins_results.py"), run_name="recipe")
    rows = tmp_path / "results"
    ns["main"](["--bin", "12,12,12", "--num", "2", "--policies", "first-fit,best",
                "--datasets", "cut1", "--results-dir", str(rows)])
    doc = __import__("json").loads((rows / "bins_12x12x12.json").read_text())
    ff = next(r for r in doc["rows"] if r["method"] == "first-fit")
    assert ff["bin"] == [12, 12, 12] and ff["cells"]["cut1"]["paired_vs_best"]["sequences"] == 2
    text = (tmp_path / "results.md").read_text()
    assert "## Larger bins" in text and "### 12x12x12" in text
    assert "## k=0, b=1" not in text  # a 12x12 row is not a row of the 10x10 protocol's tables


def test_bins_results_network_row_gains_data_sets_one_run_at_a_time(tmp_path):
    """Fine-tunes finish one data set at a time: scoring CUT-2 under the row's label keeps CUT-1."""
    import json
    import runpy

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    ns = runpy.run_path(str(root / "recipes" / "bins_results.py"), run_name="recipe")
    rows = tmp_path / "results"
    for data in ("cut1", "cut2"):
        net = root / "docs" / "results" / "networks" / f"{data}_k0_b1.pt"
        ns["main"](["--bin", "12,12,12", "--num", "2", "--datasets", data, "--label", "fine-tuned",
                    "--checkpoint", f"{data}={net}", "--results-dir", str(rows)])
    doc = json.loads((rows / "bins_12x12x12.json").read_text())
    (row,) = [r for r in doc["rows"] if r["method"] == "fine-tuned"]
    assert sorted(row["cells"]) == ["cut1", "cut2"]
    for data in ("cut1", "cut2"):
        cell = row["cells"][data]
        assert cell["policy_kwargs"]["checkpoint"].endswith(f"{data}_k0_b1.pt")
        assert f"--datasets {data}" in cell["command"]


def test_training_configs_scale_item_sizes_with_the_bin():
    """A recipe at another --bin-size trains on the items of that size, unless told otherwise."""
    from rlpack.algorithms.alphabpp import AlphaBPPConfig
    from rlpack.algorithms.common import ModelFreeConfig
    from rlpack.training.config import parse_config

    assert AlphaBPPConfig().size_range == (2, 5)  # the 10x10x10 sets, unchanged
    assert AlphaBPPConfig(bin_size=(20, 20, 20)).size_range == (4, 10)
    assert ModelFreeConfig(bin_size=(32, 32, 32)).size_range == (6, 16)
    assert parse_config(AlphaBPPConfig, ["--bin-size", "20", "20", "20"]).size_range == (4, 10)
    assert parse_config(AlphaBPPConfig, ["--bin-size", "20", "20", "20",
                                         "--size-range", "2", "5"]).size_range == (2, 5)
