"""Tests of rlpack.data.boxes and recipes/own_boxes.py: boxes in cm onto the grid, the plan back in cm."""

from __future__ import annotations

import json
import pathlib
import runpy

import pytest

from rlpack.data import plan_in_cm, read_boxes, to_grid

ROOT = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recipes" / "data" / "boxes_cm.csv"


def test_csv_and_json_box_files_read_the_same(tmp_path):
    csv_file = tmp_path / "boxes.csv"
    csv_file.write_text("id,h,w,l\na,10,32.5,20\nb,5,7,9\n")
    json_file = tmp_path / "boxes.json"
    json_file.write_text(json.dumps([[32.5, 20, 10], {"w": 7, "l": 9, "h": 5}]))
    assert read_boxes(csv_file) == read_boxes(json_file) == [[32.5, 20.0, 10.0], [7.0, 9.0, 5.0]]


def test_bad_box_files_are_named(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("w,l\n1,2\n")
    with pytest.raises(ValueError, match="missing \\['h'\\]"):
        read_boxes(bad)
    words = tmp_path / "words.json"
    words.write_text('[[1, 2, "tall"]]')
    with pytest.raises(ValueError, match="box 0"):
        read_boxes(words)
    text = tmp_path / "boxes.txt"
    text.write_text("1,2,3\n")
    with pytest.raises(ValueError, match=".csv or .json"):
        read_boxes(text)
    with pytest.raises(FileNotFoundError):
        read_boxes(tmp_path / "none.csv")


def test_boxes_round_up_and_the_bin_rounds_down():
    grid = to_grid([[30, 30.0000001, 31], [0.5, 9.9, 10]], bin_cm=(125, 100, 99), cell_cm=10)
    assert grid.bin_size == (12, 10, 9)
    assert grid.items == [[3, 3, 4], [1, 1, 1]]


def test_boxes_that_cannot_fit_are_refused_by_name():
    with pytest.raises(ValueError, match=r"2 box\(es\).*box 0 .*along w.*box 2 .*along l, h"):
        to_grid([[121, 10, 10], [10, 10, 10], [10, 101, 101]], bin_cm=(120, 100, 100), cell_cm=10)
    with pytest.raises(ValueError, match="positive"):
        to_grid([[0, 10, 10]], bin_cm=(120, 100, 100), cell_cm=10)
    with pytest.raises(ValueError, match="smaller than one"):
        to_grid([[1, 1, 1]], bin_cm=(5, 100, 100), cell_cm=10)


def test_plan_in_cm_turns_the_real_box_with_its_cells():
    grid = to_grid([[32, 18, 9]], bin_cm=(100, 100, 100), cell_cm=10)  # [4, 2, 1] cells
    record = {"rotations": 1, "placements": [{"item": 0, "size": [2, 4, 1], "position": [3, 0, 2]}]}
    plan = plan_in_cm(record, grid)
    assert plan["unit"] == "cm" and plan["cell_cm"] == 10
    assert plan["placements"] == [{"box": 0, "size": [18.0, 32.0, 9.0], "position": [30.0, 0.0, 20.0]}]
    assert plan["utilization"] == pytest.approx(32 * 18 * 9 / 1e6)


def test_own_boxes_recipe_on_its_sample_file(tmp_path):
    main = runpy.run_path(str(ROOT / "recipes" / "own_boxes.py"), run_name="recipe")["main"]
    plan = main(["--boxes", str(SAMPLE), "--bin", "120", "100", "100", "--cell", "10",
                 "--policy", "first-fit", "--out", str(tmp_path)])
    written = json.loads((tmp_path / "plan_cm.json").read_text())
    assert written == json.loads(json.dumps(plan)) and written["unit"] == "cm"
    boxes = read_boxes(SAMPLE)
    assert 0 < written["packed_boxes"] <= len(boxes)
    for p in written["placements"]:  # every real box, as placed, lies inside the bin
        assert sorted(p["size"]) == sorted(boxes[p["box"]])
        assert all(0 <= x and x + s <= b for x, s, b in zip(p["position"], p["size"], written["bin_cm"]))
    assert (tmp_path / "placements.jsonl").exists()
