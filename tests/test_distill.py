"""Tests of the search's distillation: the teacher's visits as labels, a soft-target policy
fit, and the recipe that labels the network's own states by the search, resumes and refits."""

from __future__ import annotations

import copy
import json
import os
import pathlib
import runpy
import subprocess
import sys

import pytest
import torch

from rlpack.algorithms.imitation import TeacherLabels, fit_policy, teacher_steps
from rlpack.envs import PackingEnv
from rlpack.models import from_env
from rlpack.planners import MCTS
from rlpack.policies import make_policy

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_teacher_labels_keep_the_teacher_keys_asked_for():
    env = PackingEnv(batch_size=2, bin_size=(4, 4, 4), size_range=(1, 2), generator="rs", seed=1)
    search = MCTS(env, simulations=4, seed=0)
    td = TeacherLabels(make_policy("first-fit", env), search, label_keys=("action", "mcts_policy"))(env.reset())
    assert torch.equal(td["action"], make_policy("first-fit", env)(env.reset())["action"])
    assert td["teacher_mcts_policy"].shape == (2, env.num_actions)
    assert torch.equal(td["teacher_action"], search(env.reset())["action"])  # the same seed, the same search
    assert "mcts_policy" not in td.keys()  # only the labels asked for leave the teacher


def test_distill_search_recipe_labels_resumes_and_fits(tmp_path):
    """The network plays, the search labels its states with visits; a second call needs
    --resume and the same settings, and refits from the chunks on disk."""
    ns = runpy.run_path(str(ROOT / "recipes" / "distill_search.py"), run_name="recipe")
    run = tmp_path / "run"
    common = ["--cell", "rs_k0_b1", "--simulations", "2", "--chunk", "2", "--eval-num", "2",
              "--epochs", "1", "--run-dir", str(run)]
    summary = ns["main"]([*common, "--episodes", "2"])
    assert summary["target"] == "visits"
    chunk = torch.load(run / "labels" / "chunk_0000.pt", weights_only=False)
    assert summary["episodes"] == 2 and summary["states"] == chunk.shape[0]
    visits = chunk["mcts_policy"]
    assert torch.allclose(visits.sum(-1), torch.ones(chunk.shape[0]))
    assert not (visits > 0)[~chunk["action_mask"]].any()  # visits on feasible actions only
    assert (chunk["search_action"] == visits.argmax(-1)).float().mean() > 0.5
    with pytest.raises(SystemExit, match="--resume"):
        ns["main"]([*common, "--episodes", "2"])
    with pytest.raises(SystemExit, match="same settings"):
        ns["main"]([*common[:-4], "--chunk", "1", "--run-dir", str(run), "--episodes", "2", "--resume"])
    again = ns["main"]([*common, "--episodes", "4", "--resume", "--collect-minutes", "0", "--target", "action",
                        "--departure-weight", "5"])
    assert again["target"] == "action" and again["departure_weight"] == 5
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", "rs_k0_b1", "--departure-weight", "0"])
    assert again["states"] == summary["states"]  # --collect-minutes 0: no new chunk, the old one refitted
    # a second process labels later chunks only, and the fit takes every chunk there is
    later = ns["main"]([*common, "--episodes", "6", "--resume", "--first-chunk", "2", "--target", "action"])
    assert sorted(p.name for p in (run / "labels").glob("chunk_*.pt")) == ["chunk_0000.pt", "chunk_0002.pt"]
    assert later["episodes"] == 4
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", "rs_k0_b1", "--episodes", "200", "--first-chunk", "2"])
    assert ns["SEED"] not in range(0, 37) and ns["EVAL_SEED"] == 1_000_003
    # a candidate's record names the search loop as its last stage, over the network it started from
    results = runpy.run_path(str(ROOT / "recipes" / "cell_results.py"), run_name="recipe")
    cell = results["CELLS"]["rs_k0_b1"]
    record = ns["distilled_record"](cell.network_path, ns["parse_args"](["--cell", "rs_k0_b1"]), run,
                                    states=10, updates=3, seconds=1.0, argv=["--cell", "rs_k0_b1"])
    label = results["network_label"](results["record_summary"](cell, record))
    assert label.startswith("AlphaBPP network") and "self-critical RL + search loop (non-oracle" in label


def test_distill_search_recipe_takes_the_halving_row_as_teacher(tmp_path):
    """--teacher halving labels with the tables' halving search (rollout leaves, no value
    file), records it, and its labels are not mixed with another teacher's."""
    ns = runpy.run_path(str(ROOT / "recipes" / "distill_search.py"), run_name="recipe")
    results = runpy.run_path(str(ROOT / "recipes" / "cell_results.py"), run_name="recipe")
    cell = results["CELLS"]["rs_k0_b3"]
    kwargs = ns["teacher_kwargs"](cell, cell.network_path, "halving", 8)
    assert kwargs["root_selection"] == "halving" and "value_checkpoint" not in kwargs
    assert {k: kwargs[k] for k in ("considered_actions", "q_scale")} == {
        k: results["search_setting"]("halving", "rs_k0_b3")[k] for k in ("considered_actions", "q_scale")}
    value = ns["teacher_kwargs"](cell, cell.network_path, "value", 8)
    assert value["leaf_eval"] == "utilization" and "root_selection" not in value  # PUCT, the cell's value file
    assert ns["parse_args"](["--cell", "rs_k0_b3", "--teacher", "halving"]).simulations == 100
    assert ns["parse_args"](["--cell", "rs_k0_b3"]).simulations == 1000
    run = tmp_path / "run"
    common = ["--cell", "rs_k0_b3", "--simulations", "4", "--chunk", "1", "--eval-num", "1",
              "--epochs", "1", "--episodes", "1", "--run-dir", str(run), "--target", "action"]
    summary = ns["main"]([*common, "--teacher", "halving"])
    assert summary["teacher"] == "halving" and summary["states"] > 0
    assert json.loads((run / "labels" / "labels.json").read_text())["teacher"] == "halving"
    with pytest.raises(SystemExit, match="same settings"):
        ns["main"]([*common, "--resume"])  # the value teacher on the halving teacher's labels
    record = ns["distilled_record"](cell.network_path, ns["parse_args"](common[:2] + ["--teacher", "halving"]),
                                    run, states=1, updates=1, seconds=1.0, argv=None)
    assert record["config"]["root_selection"] == "halving" and record["config"]["leaf_eval"] == "rollout"


def test_distill_search_recipe_archives_and_restores_its_labels(tmp_path):
    """--archive keeps each chunk compressed and exact; a new run dir with --resume restores
    them before it labels more; --epochs 0 labels only; the archive's settings are kept."""
    ns = runpy.run_path(str(ROOT / "recipes" / "distill_search.py"), run_name="recipe")
    archive = tmp_path / "archive"
    common = ["--cell", "rs_k0_b1", "--simulations", "2", "--chunk", "1", "--eval-num", "1",
              "--archive", str(archive), "--target", "action"]
    first = ns["main"]([*common, "--run-dir", str(tmp_path / "a"), "--episodes", "1", "--epochs", "0"])
    assert first == {"cell": "rs_k0_b1", "teacher": "value", "episodes": 1}
    assert not (tmp_path / "a" / "distill.json").exists()  # no fit
    assert sorted(p.name for p in archive.iterdir()) == ["chunk_0000.npz", "labels.json"]
    assert (archive / "labels.json").read_text() == (tmp_path / "a" / "labels" / "labels.json").read_text()
    with pytest.raises(SystemExit, match="--resume"):  # the archive holds chunks: keeping them is asked for
        ns["main"]([*common, "--run-dir", str(tmp_path / "b"), "--episodes", "1", "--epochs", "0"])
    ns["main"]([*common, "--run-dir", str(tmp_path / "b"), "--episodes", "2", "--epochs", "0", "--resume"])
    original = torch.load(tmp_path / "a" / "labels" / "chunk_0000.pt", weights_only=False)
    restored = torch.load(tmp_path / "b" / "labels" / "chunk_0000.pt", weights_only=False)
    assert restored.shape == original.shape and set(restored.keys()) == set(original.keys())
    for key in original.keys():
        assert restored[key].dtype == original[key].dtype and torch.equal(restored[key], original[key])
    assert (archive / "chunk_0001.npz").exists()  # the chunk labelled after the restore, archived
    with pytest.raises(SystemExit, match="same settings"):
        ns["main"]([*common, "--run-dir", str(tmp_path / "c"), "--episodes", "1", "--epochs", "0",
                    "--resume", "--teacher", "halving"])
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", "rs_k0_b1", "--epochs", "-1"])


def test_fit_policy_fits_a_distribution_target():
    """A one-hot target distribution is the same loss as its action; a soft one moves the
    policy towards it; a missing target key is named."""
    env = PackingEnv(batch_size=4, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1", seed=0)
    data = teacher_steps(env, make_policy("first-fit", env), episodes=4, keys=["height_map", "buffer"])
    data.set("onehot", torch.nn.functional.one_hot(data["action"].long(), env.num_actions).float())
    torch.manual_seed(0)
    a = from_env(env, "tiny")
    b = copy.deepcopy(a)
    hard = fit_policy(a, data, epochs=1, batch_size=10_000, lr=1e-9)
    soft = fit_policy(b, data, epochs=1, batch_size=10_000, lr=1e-9, target="onehot")
    assert abs(hard["pretrain/loss"] - soft["pretrain/loss"]) < 1e-4
    assert hard["pretrain/accuracy"] == soft["pretrain/accuracy"]
    with pytest.raises(ValueError, match="target 'visits'"):
        fit_policy(a, data, epochs=1, target="visits")


def test_fit_policy_weights_states():
    """A zero weight removes a state from the loss: on one full batch the weighted loss is the
    loss of the weighted states alone, and its first step theirs; bad weights are named."""
    env = PackingEnv(batch_size=4, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1", seed=0)
    data = teacher_steps(env, make_policy("first-fit", env), episodes=4, keys=["height_map", "buffer"])
    keep = torch.arange(data.shape[0]) % 3 == 0
    data.set("w", keep.float() * 2.0)  # a common scale cancels: the loss is over the batch's weight
    torch.manual_seed(0)
    a = from_env(env, "tiny")
    b = copy.deepcopy(a)
    weighted = fit_policy(a, data, epochs=1, batch_size=10_000, lr=1e-2, weight="w")
    alone = fit_policy(b, data[keep], epochs=1, batch_size=10_000, lr=1e-2)
    assert weighted["pretrain/updates"] == alone["pretrain/updates"] == 1
    assert abs(weighted["pretrain/loss"] - alone["pretrain/loss"]) < 1e-5  # the loss before the step
    moved = [(p - q).abs().max() for p, q in zip(a.policy_parameters(), b.policy_parameters())]
    assert max(moved) < 1e-2  # Adam's first step is about lr x sign(gradient): the same signs
    with pytest.raises(ValueError, match="weight 'missing'"):
        fit_policy(a, data, epochs=1, weight="missing")
    data.set("w", -keep.float())
    with pytest.raises(ValueError, match="negative"):
        fit_policy(a, data, epochs=1, weight="w")


def test_distill_grid_script_fits_each_setting_on_shared_labels(tmp_path):
    """scripts/distill_grid.sh fits each W:LR on the labels there are, each in its own run
    folder grid/wW_lrLR, and leaves the labels as they were."""
    ns = runpy.run_path(str(ROOT / "recipes" / "distill_search.py"), run_name="recipe")
    run = tmp_path / "run"
    sizes = ["--simulations", "2", "--chunk", "2", "--eval-num", "2", "--epochs", "1"]
    ns["main"](["--cell", "rs_k0_b1", "--episodes", "2", "--run-dir", str(run), *sizes])
    labels = sorted(p.name for p in (run / "labels").iterdir())
    out = subprocess.run(["bash", "scripts/distill_grid.sh", "rs_k0_b1", "5:3e-4 1:1e-3", str(run), *sizes],
                         cwd=ROOT, env={**os.environ, "PYTHON": sys.executable}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("w5_lr3e-4 2 episodes")
    for tag, (weight, lr) in {"w5_lr3e-4": (5, 3e-4), "w1_lr1e-3": (1, 1e-3)}.items():
        fit = run / "grid" / tag
        summary = json.loads((fit / "distill.json").read_text())
        assert (summary["departure_weight"], summary["lr"], summary["target"]) == (weight, lr, "action")
        assert summary["states"] == torch.load(run / "labels" / "chunk_0000.pt", weights_only=False).shape[0]
        assert (fit / "fit.log").is_file() and (fit / "labels").resolve() == (run / "labels").resolve()
    assert sorted(p.name for p in (run / "labels").iterdir()) == labels  # the labels untouched
    missing = subprocess.run(["bash", "scripts/distill_grid.sh", "rs_k0_b1", "5:3e-4", str(tmp_path / "none")],
                             cwd=ROOT, capture_output=True, text=True)
    assert missing.returncode == 2 and "no labels" in missing.stderr


def test_distill_grid_script_restores_labels_from_an_archive(tmp_path):
    """With ``--archive DIR``, scripts/distill_grid.sh fits a run folder that has no labels yet
    on the chunks the archive holds, restored exactly; a missing archive is named."""
    ns = runpy.run_path(str(ROOT / "recipes" / "distill_search.py"), run_name="recipe")
    archive = tmp_path / "archive"
    sizes = ["--simulations", "2", "--chunk", "2", "--eval-num", "2", "--epochs", "1"]
    ns["main"](["--cell", "rs_k0_b1", "--episodes", "2", "--run-dir", str(tmp_path / "labelled"),
                "--archive", str(archive), *sizes, "--epochs", "0"])
    fresh = tmp_path / "fresh"
    env = {**os.environ, "PYTHON": sys.executable}
    out = subprocess.run(["bash", "scripts/distill_grid.sh", "rs_k0_b1", "5:3e-4", str(fresh), *sizes,
                          "--archive", str(archive)], cwd=ROOT, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    restored = torch.load(fresh / "labels" / "chunk_0000.pt", weights_only=False)
    original = torch.load(tmp_path / "labelled" / "labels" / "chunk_0000.pt", weights_only=False)
    assert set(restored.keys()) == set(original.keys())
    assert all(torch.equal(restored[k], original[k]) for k in original.keys())
    assert json.loads((fresh / "grid" / "w5_lr3e-4" / "distill.json").read_text())["states"] == original.shape[0]
    missing = subprocess.run(["bash", "scripts/distill_grid.sh", "rs_k0_b1", "5:3e-4", str(tmp_path / "other"),
                              f"--archive={tmp_path / 'none'}"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert missing.returncode == 2 and "no archive" in missing.stderr
