"""Tests of rlpack.evaluation and recipes/evaluate.py: numbers, plan schema, replay, bad data, PNGs."""

from __future__ import annotations

import json
import pathlib
import runpy

import pytest
import torch

from rlpack.data import zhao_path
from rlpack.evaluation import (
    Dataset,
    evaluate,
    load_dataset,
    paired_difference,
    read_jsonl,
    replay_episode,
    write_jsonl,
)
from rlpack.render import height_map

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCHEMA = ["dataset", "sequence_index", "bin", "buffer_size", "rotations", "rules", "items",
          "placements", "packed_items", "utilization"]


def recipe(name: str) -> dict:
    """A recipe's namespace (recipes are scripts, so load them by path)."""
    return runpy.run_path(str(ROOT / "recipes" / name), run_name="recipe")


# ---------------------------------------------------------------------- data
def test_load_dataset_generators_and_files(tmp_path):
    d = load_dataset("cut1", first=3, num=2, seed=4)
    assert (d.name, d.indices, d.seed) == ("cut1", [3, 4], 4)
    path = tmp_path / "seqs.json"
    path.write_text(json.dumps([[[2, 2, 2]], [[3, 3, 3], [2, 2, 2]], [[4, 4, 4]]]))
    d = load_dataset(path, first=1, num=2)
    assert d.name == "seqs.json" and d.indices == [1, 2]
    assert [s.tolist() for s in d.sequences] == [[[3, 3, 3], [2, 2, 2]], [[4, 4, 4]]]


@pytest.mark.skipif(not zhao_path("cut1").exists(), reason="Zhao test files not present")
def test_load_zhao_file_by_name():
    d = load_dataset("zhao:cut1", first=1, num=2)
    assert d.name == "cut_1.pt" and d.indices == [1, 2] and len(d.sequences) == 2


def test_missing_and_corrupt_data_give_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_dataset(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00 definitely not a torch file")
    with pytest.raises(ValueError, match="bad.pt"):
        load_dataset(bad)
    broken = tmp_path / "broken.json"
    broken.write_text("[[[2, 2, 2]]")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_dataset(broken)
    short = tmp_path / "short.json"
    short.write_text("[[[2, 2, 2]]]")
    with pytest.raises(ValueError, match="holds 1 sequences"):
        load_dataset(short, first=1, num=1)
    with pytest.raises(ValueError, match="unknown Zhao data set"):
        load_dataset("zhao:cut3")


def test_recipe_bad_data_error_names_the_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    main = recipe("evaluate.py")["main"]
    with pytest.raises(ValueError, match="bad.pt"):
        main(["--data", str(bad), "--out", str(tmp_path / "out"), "--no-progress"])


# ---------------------------------------------------------------- evaluation
@pytest.mark.parametrize("policy,b,k", [("first-fit", 1, 0), ("best", 3, 1), ("random", 2, 0)])
def test_placements_replay_to_the_printed_numbers(tmp_path, policy, b, k):
    data = load_dataset("rs", first=0, num=5, seed=1)
    result = evaluate(policy, data, buffer_size=b, rotations=k)
    path = tmp_path / "placements.jsonl"
    write_jsonl(path, result.episodes)
    records = read_jsonl(path)
    assert len(records) == 5
    for rec, seq, n, u in zip(records, data.sequences, result.packed_items, result.utilization):
        assert list(rec) == SCHEMA
        assert rec["items"] == seq.tolist() and rec["bin"] == [10, 10, 10]
        assert (rec["buffer_size"], rec["rotations"], rec["rules"]) == (b, k, "paper")
        assert rec["packed_items"] == int(n) == len(rec["placements"])
        assert 0 < rec["utilization"] == float(u) <= 1
        got = replay_episode(rec)  # every placement re-placed on a fresh height map
        assert got["packed_items"] == rec["packed_items"]
        assert got["utilization"] == rec["utilization"]
        assert got["height_map"] == height_map(rec).tolist()


def test_replay_catches_broken_plans():
    data = Dataset("demo", [0], [torch.tensor([[2, 2, 2], [3, 3, 3], [2, 2, 3]])], "demo")
    rec = evaluate("first-fit", data, buffer_size=1).episodes[0]
    assert rec["packed_items"] == 3
    wrong_z = json.loads(json.dumps(rec))
    wrong_z["placements"][1]["position"][2] += 1
    with pytest.raises(ValueError, match="rests at"):
        replay_episode(wrong_z)
    skipped = json.loads(json.dumps(rec))
    skipped["placements"] = skipped["placements"][1:]  # item 1 before item 0 with b=1
    with pytest.raises(ValueError, match="not in the buffer"):
        replay_episode(skipped)
    turned = json.loads(json.dumps(rec))
    turned["placements"][2]["size"] = [2, 3, 2]
    with pytest.raises(ValueError, match="not an orientation"):
        replay_episode(turned)


def test_evaluate_summary_and_json():
    result = evaluate("first-fit", load_dataset("cut2", first=1, num=4), buffer_size=2)
    cell = result.to_json()
    assert cell["oracle"] is False and cell["episodes"] == 4
    assert cell["mean"]["packed_items"] == pytest.approx(float(result.packed_items.double().mean()))
    assert cell["stderr"]["utilization"] >= 0 and cell["wall_time_s"] > 0
    assert [r["sequence_index"] for r in cell["per_sequence"]] == [1, 2, 3, 4]


def test_recipe_writes_results_plans_and_png(tmp_path, capsys):
    out = tmp_path / "run"
    main = recipe("evaluate.py")["main"]
    summary = main(["--policy", "first-fit", "--data", "cut2", "rs", "--num", "3",
                    "--buffer-size", "2", "--out", str(out), "--render", "1", "--no-progress"])
    text = capsys.readouterr().out
    assert "cut2" in text and "rs" in text and "counts and utilisation match" in text
    results = json.loads((out / "results.json").read_text())
    assert results == json.loads(json.dumps(summary))
    assert results["oracle"] is False and results["config"]["buffer_size"] == 2
    assert [c["dataset"] for c in results["cells"]] == ["cut2", "rs"]
    assert set(results["versions"]) >= {"torch", "torchrl", "tensordict", "rlpack"}
    assert len(read_jsonl(out / "placements.jsonl")) == 6
    png = out / "cut2_1.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_paired_difference_counts_per_sequence():
    data = load_dataset("cut1", first=1, num=6, seed=4)
    a, b = evaluate("best", data), evaluate("first-fit", data)
    gap = paired_difference(a, b)
    diff = a.utilization.double() - b.utilization.double()
    assert gap["mean"] == pytest.approx(float(diff.mean()))
    assert gap["stderr"] == pytest.approx(float(diff.std() / 6 ** 0.5))
    assert gap["wins"] + gap["ties"] + gap["losses"] == gap["sequences"] == 6
    same = paired_difference(a, a)
    assert same["mean"] == 0 and same["ties"] == 6
    with pytest.raises(ValueError, match="same sequences"):
        paired_difference(a, evaluate("best", load_dataset("cut1", first=1, num=6, seed=5)))


def test_recipe_against_prints_the_paired_difference(tmp_path, capsys):
    main = recipe("evaluate.py")["main"]
    summary = main(["--policy", "first-fit", "--data", "cut1", "--num", "4", "--buffer-size", "1",
                    "--against", "best", "--out", str(tmp_path / "run"), "--render", "0",
                    "--no-progress"])
    against = summary["cells"][0]["against"]
    assert against["policy"] == "best" and against["difference"]["sequences"] == 4
    assert "minus best" in capsys.readouterr().out


# ------------------------------------------------------------------- results
def test_results_table_rows_and_markdown(tmp_path):
    ns = recipe("results_table.py")
    rows_dir = tmp_path / "results"
    row = {"method": "demo", "source": "measured", "rotations": 0, "buffer_size": 1,
           "rules": "paper", "cells": {"cut1": {"packed_items": 14.0, "utilization": 0.5,
                                                 "stderr_utilization": 0.01, "wall_time_s": 1.0,
                                                 "cpu_time_s": 0.9}}}
    ns["update_rows"](rows_dir / "demo.json", [row], "Demo rows")
    ns["update_rows"](rows_dir / "demo.json", [{**row, "source": "again"}], "Demo rows")
    doc = json.loads((rows_dir / "demo.json").read_text())
    assert [r["source"] for r in doc["rows"]] == ["again"]  # same method and setting: replaced
    text = ns["render_markdown"](rows_dir)
    assert "## k=0, b=1" in text and "| demo | 14.0 / 50.0% ±1.0 | – | – | again |" in text
    # --merge: one checkpoint per data set fills one row, each cell keeping its own origin
    rs = {"rs": {**row["cells"]["cut1"], "utilization": 0.4, "policy_kwargs": {"checkpoint": "b"}}}
    ns["update_rows"](rows_dir / "demo.json", [{**row, "source": "merged", "cells": rs}],
                      "Demo rows", merge=True)
    (merged,) = json.loads((rows_dir / "demo.json").read_text())["rows"]
    assert sorted(merged["cells"]) == ["cut1", "rs"] and merged["source"] == "again"
    assert merged["cells"]["rs"]["policy_kwargs"] == {"checkpoint": "b"}


def test_committed_results_cover_the_nine_cells():
    path = ROOT / "docs" / "results" / "heuristics.json"
    if not path.exists():
        pytest.skip("results not generated yet")
    rows = json.loads(path.read_text())["rows"]
    cells = {(r["method"], r["rotations"], r["buffer_size"], d) for r in rows for d in r["cells"]}
    for k, b in ((0, 1), (1, 1), (0, 3)):
        for d in ("cut1", "cut2", "rs"):
            assert ("best", k, b, d) in cells


def test_results_table_training_summary(tmp_path):
    from rlpack.training import RunLogger
    ns = recipe("results_table.py")
    with pytest.raises(FileNotFoundError, match="config.json"):
        ns["training_summary"](tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"data": "cut1"}))
    log = RunLogger(tmp_path, "demo", wandb_mode="disabled")
    for frames in (10, 20, 30):
        log.log({"time/iteration_s": 1.5}, step=frames)
    log.log({"eval/utilization": 0.61234}, step=30)
    summary = ns["training_summary"](tmp_path)
    assert (summary["frames"], summary["iterations"], summary["wall_time_s"]) == (30, 3, 4.5)
    assert summary["config"] == {"data": "cut1"} and summary["held_out_eval"] == [[30, 0.6123]]


def test_search_study_writes_one_row_per_setting(tmp_path):
    ckpt = ROOT / "docs" / "results" / "alphabpp_cut1_warm_network.pt"
    if not ckpt.exists():
        pytest.skip("no committed AlphaBPP network")
    ns = recipe("search_study.py")
    doc = ns["main"](["--checkpoint", str(ckpt), "--num", "2", "--simulations", "2",
                      "--out", str(tmp_path / "study.json")])
    assert len(doc["rows"]) == 1 + len(ns["SETTINGS"])
    assert [r["oracle"] for r in doc["rows"]][:3] == [False, True, True]
    assert json.loads((tmp_path / "study.json").read_text())["rows"] == json.loads(json.dumps(doc["rows"]))


def test_committed_results_render():
    """Every rows file in docs/results/ has the row schema (other JSON belongs elsewhere)."""
    text = recipe("results_table.py")["render_markdown"](ROOT / "docs" / "results")
    assert "## k=0, b=1" in text and "| best |" in text


def test_cells_section_sums_a_networks_runs_and_says_what_was_not_recorded(tmp_path):
    """The per-cell table: paired rows, the distance to each published figure, and the
    training chain (a continuation's start under ``earlier``) summed first stage first."""
    ns = recipe("results_table.py")
    paired = {"mean": -0.0065, "stderr": 0.0128, "wins": 43, "ties": 5, "losses": 52, "sequences": 100}
    study = {"cells": {"cut2_k0_b3": {
        "network_sha256": "abc",
        "test": {"network": {"utilization": 0.745}, "network_minus_best": paired},
        "further": {"network_minus_best": paired},
        "search": {"search_minus_network": {**paired, "mean": 0.0177}},
        "training": {"minutes": 94.0, "frames": 2_000_000, "rl_stage": True, "rl_updates": 600,
                     "command": "python recipes/train.py B",
                     "earlier": {"pretrain_teacher": "best", "rl_stage": True, "frames": 1_000_000,
                                 "command": "python recipes/train.py A"}}},
        "cut2_k0_b3 (docs/results/networks/alphabpp/cut2_k0_b3.pt)": {"test": {}}}}
    path = tmp_path / "cells.json"
    path.write_text(json.dumps(study))
    published = [{"method": "AlphaGo adaptation (Puche & Lee 2022)", "rotations": 0, "buffer_size": 3,
                  "cells": {"cut2": {"utilization": 0.771}}}]
    lines = ns["_cells_section"](path, published)
    rows = [line for line in lines if line.startswith("| cut2")]
    assert rows == ["| cut2_k0_b3 | 74.5% | -0.65 ± 1.28 (43/5/52) | -0.65 ± 1.28 (43/5/52) | – | "
                    "+1.77 ± 1.28 (43/5/52) | – | – | – | – | – | 77.1 (-2.6) |"]
    # the generated check of the same network file (by digest), the larger set when several
    checks = [{"cell": "cut2_k0_b3", "network_sha256": digest,
               "network_minus_best": {**paired, "mean": mean, "sequences": n}}
              for digest, mean, n in (("abc", 0.009, 3000), ("abc", 0.5, 10), ("old", 0.5, 9000))]
    (tmp_path / "generated_check.json").write_text(json.dumps({"rows": checks}))
    row = next(line for line in ns["_cells_section"](path, published) if line.startswith("| cut2"))
    assert "| -0.65 ± 1.28 (43/5/52) | +0.90 ± 1.28 (43/5/52; 3000 seqs) | +1.77" in row
    made = next(line for line in lines if line.startswith("- `cut2_k0_b3`"))
    assert "supervised (best) + self-critical RL; 94 min (+ 1 run whose minutes were not recorded)" in made
    assert "3.00 M frames; 600 RL updates" in made
    assert made.index("train.py A") < made.index("train.py B")
    assert ns["_cells_section"](tmp_path / "absent.json", published) == []


def test_readme_results_summary_is_the_committed_rows():
    """The README's summary table is generated from docs/results/*.json (kept in step)."""
    ns = recipe("results_table.py")
    start, end = ns["README_MARKERS"]
    readme = (ROOT / "README.md").read_text()
    block = readme.split(start, 1)[1].split(end, 1)[0].lstrip("\n")
    assert block == ns["render_summary"](ROOT / "docs" / "results"), (
        "README results summary is stale: run python recipes/results_table.py --render-only")
    assert "| 0, 1 | CUT-1 | best " in block


def test_update_readme_replaces_only_the_summary_block(tmp_path):
    ns = recipe("results_table.py")
    start, end = ns["README_MARKERS"]
    path = tmp_path / "README.md"
    path.write_text(f"intro\n{start}\nold table\n{end}\nafter\n")
    assert ns["update_readme"](path, "| new |\n")
    assert path.read_text() == f"intro\n{start}\n| new |\n{end}\nafter\n"
    path.write_text("no markers\n")
    assert not ns["update_readme"](path, "| new |\n")


# -------------------------------------------------- the recipe checks its options first
def _tiny_net(path, **shape):
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    return save_checkpoint(path, PackingNet(EnvShape((10, 10, 10), **shape), "tiny"))


def _quick(tmp_path, *extra):
    return ["--data", "cut1", "--num", "3", "--buffer-size", "1", "--out", str(tmp_path / "out"),
            "--render", "0", "--no-progress", *extra]


def test_recipe_names_a_training_checkpoint_given_as_a_network(tmp_path):
    from rlpack.training import save_checkpoint

    ckpt = tmp_path / "run" / "checkpoint.pt"
    save_checkpoint(ckpt, {"algo": {"network": {}}, "rng": {}, "iteration": 3, "config": {},
                           "algorithm": "ppo", "best_eval": 0.5})
    main = recipe("evaluate.py")["main"]
    with pytest.raises(ValueError, match=r"training checkpoint .*'ppo', iteration 3.*network\.pt"):
        main(["--policy", "network", "--checkpoint", str(ckpt), *_quick(tmp_path)])
    assert not (tmp_path / "out").exists()


def test_recipe_names_the_setting_a_network_was_not_made_for(tmp_path):
    net = _tiny_net(tmp_path / "net.pt", buffer_size=3, rotations=1)
    main = recipe("evaluate.py")["main"]
    with pytest.raises(ValueError, match=r"--checkpoint: .*is for buffer_size=3, rotations=1, the env "
                                         r"has buffer_size=1, rotations=0"):
        main(["--policy", "network", "--checkpoint", str(net), *_quick(tmp_path)])


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_recipe_device_cuda_without_a_gpu_fails_before_any_work(tmp_path):
    main = recipe("evaluate.py")["main"]
    with pytest.raises(ValueError, match="no CUDA GPU"):
        main(["--device", "cuda", *_quick(tmp_path)])
    assert not (tmp_path / "out").exists()


def test_recipe_out_that_is_a_file_fails_before_any_work(tmp_path):
    (tmp_path / "out").write_text("not a folder")
    main = recipe("evaluate.py")["main"]
    with pytest.raises(FileExistsError, match="is an existing file"):
        main(_quick(tmp_path))


def test_recipe_item_tails_needs_a_training_file_before_any_work(tmp_path, capsys):
    main = recipe("evaluate.py")["main"]
    with pytest.raises(SystemExit):
        main(["--policy", "mcts", "--simulations", "2", "--item-tails", *_quick(tmp_path)])
    assert "--item-tails continues the training sequences of --item-data" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_recipe_value_leaves_read_a_value_file_and_only_for_the_planner(tmp_path, capsys):
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    net = _tiny_net(tmp_path / "net.pt")
    main = recipe("evaluate.py")["main"]
    with pytest.raises(SystemExit):
        main(["--policy", "network", "--checkpoint", str(net), "--value-checkpoint", str(net),
              *_quick(tmp_path)])
    assert "--value-checkpoint only apply to --policy mcts" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a value file"):
        main(["--policy", "mcts", "--simulations", "2", "--checkpoint", str(net), "--rollout-policy",
              "prior", "--value-checkpoint", str(net), *_quick(tmp_path)])
    value = save_checkpoint(tmp_path / "value.pt", PackingNet(EnvShape((10, 10, 10)), "tiny"),
                            value_target="final_utilization")
    main(["--policy", "mcts", "--simulations", "2", "--checkpoint", str(net), "--rollout-policy", "prior",
          "--value-checkpoint", str(value), *_quick(tmp_path)])
    assert (tmp_path / "out").is_dir()
    with pytest.raises(SystemExit):
        main(["--policy", "mcts", "--simulations", "2", "--checkpoint", str(net), "--leaf-mix", "0.5",
              *_quick(tmp_path)])
    assert "--leaf-mix mixes a rollout with the value of --value-checkpoint" in capsys.readouterr().err
    main(["--policy", "mcts", "--simulations", "2", "--checkpoint", str(net), "--rollout-policy", "prior",
          "--value-checkpoint", str(value), "--leaf-mix", "0.5", *_quick(tmp_path)])


def test_recipe_checks_the_against_policy_before_any_work(tmp_path):
    main = recipe("evaluate.py")["main"]
    with pytest.raises(SystemExit):  # no checkpoint at all for --against network
        main(["--policy", "mcts", "--simulations", "2", "--against", "network", *_quick(tmp_path)])
    with pytest.raises(FileNotFoundError, match="--against-checkpoint: .*missing.pt"):
        main(["--policy", "first-fit", "--against", "network", "--against-checkpoint",
              str(tmp_path / "missing.pt"), *_quick(tmp_path)])
    with pytest.raises(SystemExit):
        main(["--against-checkpoint", "x.pt", *_quick(tmp_path)])  # without --against
    assert not (tmp_path / "out").exists()


def test_recipe_against_network_takes_the_main_or_its_own_checkpoint(tmp_path):
    net = _tiny_net(tmp_path / "net.pt")
    main = recipe("evaluate.py")["main"]
    same = main(["--policy", "network", "--checkpoint", str(net), "--against", "network",
                 *_quick(tmp_path)])
    gap = same["cells"][0]["against"]["difference"]
    assert gap["ties"] == 3 and gap["mean"] == 0  # the same network on the same sequences
    other = main(["--policy", "network", "--checkpoint", str(net), "--against", "network",
                  "--against-checkpoint", str(_tiny_net(tmp_path / "other.pt")), *_quick(tmp_path)])
    assert other["config"]["against_kwargs"] == {"checkpoint": str(tmp_path / "other.pt")}


def test_recipe_writes_the_main_results_before_the_comparison(tmp_path):
    from rlpack.policies import POLICIES, register_policy

    def fails_on_real_data(env, **kwargs):  # builds on the one-row check, fails on the data
        if env.batch_size[0] > 1:
            raise RuntimeError("comparison failed")
        return POLICIES["first-fit"](env, **kwargs)

    register_policy("fails-later", fails_on_real_data)
    try:
        main = recipe("evaluate.py")["main"]
        with pytest.raises(RuntimeError, match="comparison failed"):
            main(["--policy", "best", "--against", "fails-later", *_quick(tmp_path)])
    finally:
        del POLICIES["fails-later"]
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["cells"][0]["episodes"] == 3 and "against" not in results["cells"][0]
    assert len(read_jsonl(tmp_path / "out" / "placements.jsonl")) == 3
