"""Tests for rlpack.data: Zhao et al. (2021) files, sequence generators and file I/O."""

from __future__ import annotations

import json
import os
import pathlib
import pickle

import numpy as np
import pytest
import torch

from rlpack.data import (
    GENERATORS,
    cut_bin,
    generate_cut1,
    generate_cut2,
    generate_rs,
    load_sequences,
    make_sequences,
    max_sequence_length,
    pad_sequences,
    save_sequences,
    validate_sequences,
    zhao_path,
)
from rlpack.data.io import _load_legacy_pt

ZHAO_NAMES = ("cut1", "cut2", "rs")
BIN_CASES = [  # (bin_size, size_range)
    ((10, 10, 10), (2, 5)),
    ((6, 8, 5), (2, 5)),
    ((20, 20, 10), (2, 5)),
    ((7, 9, 11), (3, 4)),  # 10 = 3+7 / 4+6 but never 5+5: exercises the splittability rule
    ((4, 4, 4), (2, 2)),
]


# ------------------------------------------------------------------------- helpers
def drop_failure(sizes: torch.Tensor, positions: torch.Tensor, bin_size) -> str | None:
    """Drop each item, in order, at its recorded (x, y) on a height map.

    Returns None when every item comes to rest at its recorded z with its whole
    footprint supported and the bin ends full, else a description of the first failure.
    """
    heights = np.zeros(bin_size[:2], dtype=np.int64)
    for i, ((w, l, h), (x, y, z)) in enumerate(zip(sizes.tolist(), positions.tolist())):
        under = heights[x : x + w, y : y + l]
        if under.max() != z or under.min() != z:
            return f"item {i} at z={z} lands on heights {under.min()}..{under.max()}"
        heights[x : x + w, y : y + l] = z + h
    if not (heights == bin_size[2]).all():
        return "bin not full at the end"
    return None


def occupancy(sizes: torch.Tensor, positions: torch.Tensor, bin_size) -> np.ndarray:
    """How many items cover each cell (raises if an item leaves the bin)."""
    grid = np.zeros(bin_size, dtype=np.int64)
    for (w, l, h), (x, y, z) in zip(sizes.tolist(), positions.tolist()):
        assert min(x, y, z) >= 0 and x + w <= bin_size[0] and y + l <= bin_size[1] and z + h <= bin_size[2]
        grid[x : x + w, y : y + l, z : z + h] += 1
    return grid


def rests_on(sizes: torch.Tensor, positions: torch.Tensor, j: int, i: int) -> bool:
    """Item j rests on item i: i's top touches j's bottom with footprint overlap > 0."""
    (wi, li, hi), (xi, yi, zi) = sizes[i].tolist(), positions[i].tolist()
    (wj, lj, _), (xj, yj, zj) = sizes[j].tolist(), positions[j].tolist()
    overlap_x = min(xi + wi, xj + wj) - max(xi, xj)
    overlap_y = min(yi + li, yj + lj) - max(yi, yj)
    return zi + hi == zj and overlap_x > 0 and overlap_y > 0


# ------------------------------------------------------------------ Zhao data files
@pytest.fixture(scope="module")
def zhao():
    """The three Zhao sets, loaded from .pt and .json."""
    missing = [str(zhao_path(n)) for n in ZHAO_NAMES if not zhao_path(n).is_file()]
    if missing:
        pytest.skip(f"Zhao 2021 data files not found (set RLPACK_ZHAO_DIR): {missing}")
    return {
        name: (load_sequences(zhao_path(name)), load_sequences(zhao_path(name).with_suffix(".json")))
        for name in ZHAO_NAMES
    }


@pytest.mark.parametrize("name", ZHAO_NAMES)
def test_zhao_counts_and_pt_json_agree(zhao, name):
    from_pt, from_json = zhao[name]
    assert len(from_pt) == len(from_json) == 2100
    assert all(torch.equal(a, b) for a, b in zip(from_pt, from_json))
    validate_sequences(from_pt, (10, 10, 10))


@pytest.mark.parametrize("name", ["cut1", "cut2"])
def test_zhao_cut_volumes_and_sentinel_stripped(zhao, name):
    for s, seq in enumerate(zhao[name][0]):
        assert int(seq.prod(dim=1).sum()) == 1000, f"sequence {s}"
        assert seq.max() <= 5 and seq.min() >= 2, f"sequence {s}"


def test_zhao_cut1_opens_with_full_bottom_layer(zhao):
    for s, seq in enumerate(zhao["cut1"][0]):
        footprints = np.cumsum((seq[:, 0] * seq[:, 1]).numpy())
        assert 100 in footprints, f"sequence {s}"


def test_zhao_rs_has_100_items(zhao):
    assert all(len(seq) == 100 for seq in zhao["rs"][0])


def test_zhao_legacy_reader_matches_torch(zhao):
    """The restricted fallback reader gives the same lists as torch.load."""
    raw = _load_legacy_pt(zhao_path("cut1"))
    assert len(raw) == 2100
    assert all(torch.equal(torch.tensor(a), b) for a, b in zip(raw, zhao["cut1"][0]))  # cut_1 has no sentinel


# ----------------------------------------------------------------------- generators
@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_generators_reproducible(name):
    generate = GENERATORS[name]
    assert torch.equal(generate(3, seed=7), generate(3, seed=7))
    assert not torch.equal(generate(3, seed=7), generate(4, seed=7))
    assert not torch.equal(generate(3, seed=7), generate(3, seed=8))
    # any consumer order gives the same sequences
    batch = make_sequences(name, 3, first=5, seed=7)
    assert all(torch.equal(batch[k], generate(5 + k, seed=7)) for k in range(3))


@pytest.mark.parametrize("bin_size,size_range", BIN_CASES)
@pytest.mark.parametrize("name", ["cut1", "cut2"])
def test_cut_is_exact_ordered_and_droppable(name, bin_size, size_range):
    generate = GENERATORS[name]
    lo, hi = size_range
    volume = bin_size[0] * bin_size[1] * bin_size[2]
    bound = max_sequence_length(name, bin_size, size_range)
    for index in range(30):
        sizes, positions = generate(index, seed=1, bin_size=bin_size, size_range=size_range, return_positions=True)
        assert torch.equal(sizes, generate(index, seed=1, bin_size=bin_size, size_range=size_range))
        assert sizes.dtype == positions.dtype == torch.long and sizes.shape == positions.shape
        assert lo <= sizes.min() and sizes.max() <= hi
        assert int(sizes.prod(dim=1).sum()) == volume and len(sizes) <= bound
        assert (occupancy(sizes, positions, bin_size) == 1).all()
        if name == "cut1":
            assert (positions[1:, 2] >= positions[:-1, 2]).all()
        else:
            for j in range(len(sizes)):
                assert not any(rests_on(sizes, positions, j, i) for i in range(j + 1, len(sizes)))
        failure = drop_failure(sizes, positions, bin_size)
        assert failure is None, f"index {index}: {failure}"


def test_cut_bin_direct_and_statistics():
    sizes, positions = cut_bin(np.random.default_rng(0))
    assert (occupancy(sizes, positions, (10, 10, 10)) == 1).all()
    # the generators should resemble the published sets (mean ~26 items, ~18% of CUT-2
    # sequences opening with a full bottom layer)
    cut2 = make_sequences("cut2", 300, seed=3)
    mean_len = np.mean([len(s) for s in cut2])
    assert 24 < mean_len < 29
    full_layer = np.mean([100 in np.cumsum((s[:, 0] * s[:, 1]).numpy()) for s in cut2])
    assert 0.08 < full_layer < 0.3


def test_rs_sizes():
    seqs = make_sequences("rs", 5, seed=2, length=64)
    assert all(s.shape == (64, 3) and s.dtype == torch.long for s in seqs)
    items = torch.cat(seqs)
    assert items.min() == 2 and items.max() == 5
    assert len({tuple(x) for x in items.tolist()}) > 50  # most of the 64 types appear
    assert generate_rs(0, size_range=(3, 3), length=4).eq(3).all()


def test_max_sequence_length():
    assert max_sequence_length("rs", (10, 10, 10), (2, 5), length=77) == 77
    assert max_sequence_length("cut1", (10, 10, 10), (2, 5)) == 125
    assert max_sequence_length("cut2", (6, 8, 5), (2, 5)) == 30


def test_generator_bad_inputs():
    with pytest.raises(ValueError, match="cut1.*cut2.*rs"):
        make_sequences("cut3", 1)
    with pytest.raises(ValueError, match="valid names"):
        max_sequence_length("nope", (10, 10, 10), (2, 5))
    with pytest.raises(ValueError, match="min must be >= 1"):
        generate_rs(0, size_range=(0, 5))
    with pytest.raises(ValueError, match=r"min \(4\) must be <= max \(3\)"):
        generate_cut1(0, size_range=(4, 3))
    with pytest.raises(ValueError, match="exceeds the smallest bin dimension"):
        generate_cut2(0, bin_size=(10, 10, 4), size_range=(2, 5))
    with pytest.raises(ValueError, match="cannot be cut"):
        generate_cut1(0, bin_size=(5, 6, 7), size_range=(3, 4))
    with pytest.raises(ValueError, match="index and seed"):
        generate_cut1(-1)


# ----------------------------------------------------------------------------- I/O
def test_save_load_roundtrip(tmp_path):
    seqs = make_sequences("cut2", 4, seed=5) + [torch.tensor([[2, 3, 4]])]
    path = tmp_path / "seqs.json"
    save_sequences(path, seqs)
    loaded = load_sequences(path, bin_size=(10, 10, 10))
    assert len(loaded) == 5 and all(torch.equal(a, b) for a, b in zip(seqs, loaded))
    assert sorted(os.listdir(tmp_path)) == ["seqs.json"]  # no temp file left behind
    save_sequences(path, [[[5, 5, 5]]])  # overwrite, from plain lists
    assert json.loads(path.read_text()) == [[[5, 5, 5]]]


def test_sentinel_stripping(tmp_path):
    """Zero rows are padding everywhere; a bin-sized last item is an end marker only in Zhao's files."""
    rows = [[[2, 2, 2], [10, 10, 10], [0, 0, 0]], [[3, 3, 3], [20, 20, 10]]]
    mine = tmp_path / "s.json"
    mine.write_text(json.dumps(rows))
    assert [s.tolist() for s in load_sequences(mine)] == [[[2, 2, 2], [10, 10, 10]], [[3, 3, 3], [20, 20, 10]]]
    assert [s.tolist() for s in load_sequences(mine, end_marker=True)] == [[[2, 2, 2]], [[3, 3, 3], [20, 20, 10]]]
    zhao_copy = tmp_path / "cut_2.json"  # Zhao's test set as JSON: its documented end marker goes
    zhao_copy.write_text(json.dumps(rows))
    assert [s.tolist() for s in load_sequences(zhao_copy)] == [[[2, 2, 2]], [[3, 3, 3], [20, 20, 10]]]
    assert [s.tolist() for s in load_sequences(zhao_copy, bin_size=(20, 20, 10))] == [
        [[2, 2, 2], [10, 10, 10]],
        [[3, 3, 3]],
    ]
    assert [s.tolist() for s in load_sequences(zhao_copy, end_marker=False)][0] == [[2, 2, 2], [10, 10, 10]]


def test_user_json_keeps_a_bin_sized_last_item(tmp_path):
    path = tmp_path / "mine.json"
    save_sequences(path, [[[2, 2, 2], [10, 10, 10]]])
    assert load_sequences(path, bin_size=(10, 10, 10))[0].tolist() == [[2, 2, 2], [10, 10, 10]]


def test_missing_zhao_files_name_the_environment_variable(tmp_path, monkeypatch):
    from rlpack.data import find_zhao
    from rlpack.evaluation import load_dataset

    monkeypatch.setenv("RLPACK_ZHAO_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="RLPACK_ZHAO_DIR"):
        find_zhao("cut1")
    with pytest.raises(FileNotFoundError, match="RLPACK_ZHAO_DIR"):
        load_dataset("zhao:cut2")


def test_load_errors(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_sequences(missing)
    for name in ("garbage.pt", "garbage.json"):
        bad = tmp_path / name
        bad.write_bytes(b"\x80\x02\xffnot a pickle\x00\x13\x37" * 10)
        with pytest.raises(ValueError, match=name):
            load_sequences(bad)
    unknown = tmp_path / "seqs.csv"
    unknown.write_text("2,3,4\n")
    with pytest.raises(ValueError, match="unknown sequence file format"):
        load_sequences(unknown)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"a": 1}))
    with pytest.raises(ValueError, match="expected a list of sequences"):
        load_sequences(wrong)
    wrong.write_text(json.dumps([[[2, 2, 2]], [[2, 2, 2], [3, 3]]]))
    with pytest.raises(ValueError, match="sequence 1 item 1"):
        load_sequences(wrong)
    oversize = tmp_path / "big.json"
    oversize.write_text(json.dumps([[[2, 2, 2], [2, 11, 2]]]))
    with pytest.raises(ValueError, match=r"big.json.*sequence 0 item 1.*along y"):
        load_sequences(oversize, bin_size=(10, 10, 10))


class _MakeDir:
    """Pickles to a call of os.mkdir: must never run on load."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return os.mkdir, (self.path,)


def test_pt_with_code_is_refused(tmp_path):
    target = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:  # legacy torch layout: magic, protocol, sys_info, object, keys
        for record in (0x1950A86A20F9469CFC6C, 1001, {"little_endian": True}, [_MakeDir(str(target))], []):
            pickle.dump(record, f, protocol=2)
    with pytest.raises(ValueError, match="evil.pt"):
        load_sequences(path)
    assert not target.exists()


def test_validate_sequences():
    good = torch.tensor([[2, 2, 2], [10, 10, 10]])
    validate_sequences([good], (10, 10, 10))
    cases = [
        (torch.tensor([[2, 2, 2], [2, 0, 2]]), "sequence 1 item 1.*not positive"),
        (torch.tensor([[2, 2, 2], [2, 2, -3]]), "sequence 1 item 1.*not positive"),
        (torch.tensor([[2, 2, 2], [2, 2, 11]]), "sequence 1 item 1.*along z"),
        (torch.tensor([[2, 2]]), r"sequence 1 has shape \[1, 2\]"),
        (torch.tensor([2, 2, 2]), r"sequence 1 has shape \[3\]"),
        (torch.zeros(0, 3, dtype=torch.long), "sequence 1 is empty"),
        (torch.tensor([[2.0, 2.0, 2.0]]), "sequence 1 has dtype"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            validate_sequences([good, bad], (10, 10, 10))


def test_pad_sequences():
    seqs = [torch.tensor([[2, 3, 4]]), torch.tensor([[5, 5, 5], [2, 2, 2]])]
    batch = pad_sequences(seqs)
    assert batch.shape == (2, 2, 3) and batch.dtype == torch.long
    assert batch[0, 1].tolist() == [0, 0, 0] and batch[1].tolist() == [[5, 5, 5], [2, 2, 2]]
    assert pad_sequences(seqs, length=5).shape == (2, 5, 3)
    with pytest.raises(ValueError, match="sequence 1 has 2 items"):
        pad_sequences(seqs, length=1)


def test_zhao_path(monkeypatch):
    assert zhao_path("cut1", "/x").as_posix() == "/x/cut_1.pt"
    assert zhao_path("cut2", "/x").name == "cut_2.pt" and zhao_path("rs", "/x").name == "rs.pt"
    monkeypatch.setenv("RLPACK_ZHAO_DIR", "/somewhere")
    assert zhao_path("rs") == pathlib.Path("/somewhere/rs.pt")
    monkeypatch.delenv("RLPACK_ZHAO_DIR")
    repo_root = pathlib.Path(__file__).resolve().parents[1]
    assert zhao_path("cut1") == repo_root.parent / "shared" / "datasets" / "zhao2021" / "cut_1.pt"
    with pytest.raises(ValueError, match="valid names"):
        zhao_path("cut_1")
