"""The nine table cells: one settings table, config files that round-trip, committed networks."""

import argparse
import pathlib

import pytest
import torch

from rlpack.algorithms.alphabpp import AlphaBPP, AlphaBPPConfig
from rlpack.algorithms.cells import CELLS, cell_config, render_config
from rlpack.data import make_sequences
from rlpack.envs import PackingEnv
from rlpack.models import NetworkPolicy, load_network
from rlpack.training import train
from rlpack.training.config import config_from_args

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_nine_cells_of_the_paper():
    assert sorted(CELLS) == sorted(f"{d}_k{k}_b{b}" for d in ("cut1", "cut2", "rs")
                                   for k, b in ((0, 1), (1, 1), (0, 3)))
    for name, cell in CELLS.items():
        cfg = cell_config(name)
        assert (cfg["data"], cfg["eval_data"], cfg["rotations"], cfg["buffer_size"]) == (
            cell.data, cell.data, cell.rotations, cell.buffer_size)
        assert cfg["rules"] == "paper" and cfg["bin_size"] == [10, 10, 10]
        assert cfg["pretrain_teacher"] == cell.teacher and not cfg["oracle"]
    with pytest.raises(ValueError, match="unknown cell 'cut3_k0_b1'"):
        cell_config("cut3_k0_b1")


@pytest.mark.parametrize("name", sorted(CELLS))
def test_each_cell_config_file_round_trips(name):
    path = ROOT / "recipes" / "configs" / "cells" / f"{name}.yaml"
    assert path.read_text() == render_config(name), "regenerate: python -m rlpack.algorithms.cells"
    cfg = config_from_args(AlphaBPPConfig, argparse.Namespace(config=path))
    for field, value in cell_config(name).items():
        got = getattr(cfg, field)
        assert (list(got) if isinstance(got, tuple) else got) == value, field


@pytest.mark.parametrize("name", ["cut2_k1_b1", "rs_k0_b3"])
def test_a_tiny_cell_runs_all_three_stages(name, tmp_path):
    tiny = dict(bin_size=(4, 4, 4), size_range=(1, 2), net_width=8, net_depth=2,
                pretrain_episodes=8, pretrain_epochs=1, rl_iterations=2, rl_sequences=2,
                rl_samples=2, num_envs=2, simulations=2, min_replay=8, batch_size=8,
                replay_size=512, updates_per_iteration=1, iterations=4, eval_every=2,
                eval_num=2, checkpoint_every=2, precision="float32", wandb="disabled",
                progress=False, run_dir=str(tmp_path / name))
    cfg = AlphaBPPConfig(**{**cell_config(name), "bin_size": (4, 4, 4), **tiny})
    algo = AlphaBPP(cfg)
    train(algo, cfg)
    assert algo.pretrained and algo.rl_done == 2 and algo.frames > 0
    net = load_network(tmp_path / name / "network.pt")
    assert (net.shape.buffer_size, net.shape.rotations) == (cfg.buffer_size, cfg.rotations)


@pytest.mark.parametrize("name", sorted(CELLS))
def test_committed_network_of_each_cell_acts_feasibly(name):
    cell = CELLS[name]
    path = ROOT / cell.network_path
    assert path.exists(), f"{path} missing"
    assert path.stat().st_size < 2_000_000
    net = load_network(path)
    assert (net.shape.bin_size, net.shape.buffer_size, net.shape.rotations) == (
        (10, 10, 10), cell.buffer_size, cell.rotations)
    env = PackingEnv(batch_size=3, bin_size=(10, 10, 10), buffer_size=cell.buffer_size,
                     rotations=cell.rotations, rules="paper",
                     sequences=make_sequences(cell.data, 3, seed=5))
    policy = NetworkPolicy(net)
    td = env.rollout(100, policy, break_when_all_done=True)  # env raises on an infeasible move
    live = ~td["done"].squeeze(-1)
    chosen = td["action_mask"].gather(-1, td["action"][..., None]).squeeze(-1)
    assert bool(chosen[live].all()) and int(td["next", "packed_items"][:, -1].min()) > 0


def _cell_results():
    import runpy

    return runpy.run_path(str(ROOT / "recipes" / "cell_results.py"), run_name="recipe")


def test_cell_results_labels_stages_and_moves_a_relabelled_cell():
    recipe = _cell_results()
    label = recipe["stages_label"]
    assert label({"pretrain_teacher": "best", "rl_stage": True}) == "supervised + self-critical RL"
    assert label({"init_network": "x.pt", "rl_stage": True, "search_updates": 5}) == (
        "supervised + self-critical RL + search loop")
    rows = []
    a, b = CELLS["cut1_k0_b1"], CELLS["cut2_k0_b1"]
    recipe["_merge_row"](rows, "Trained network alone, greedy (A)", a, {"utilization": 0.7}, "c1")
    recipe["_merge_row"](rows, "Trained network alone, greedy (A)", b, {"utilization": 0.6}, "c2")
    assert len(rows) == 1 and sorted(rows[0]["cells"]) == ["cut1", "cut2"]
    rows = recipe["_drop_cell"](rows, "Trained network alone", a)  # cut1 moves to another label
    recipe["_merge_row"](rows, "Trained network alone, greedy (B)", a, {"utilization": 0.71}, "c3")
    assert [(r["method"][-3:], sorted(r["cells"])) for r in rows] == [("(A)", ["cut2"]),
                                                                      ("(B)", ["cut1"])]
    rows = recipe["_drop_cell"](rows, "Trained network alone", b)
    assert [r["method"][-3:] for r in rows] == ["(B)"]  # an emptied row goes
    # re-scoring the committed network keeps another file's row of the cell (--network)
    recipe["_merge_row"](rows, "AlphaBPP network, greedy (C)", a, {"utilization": 0.72},
                         "python recipes/cell_results.py --cells cut1_k0_b1 --network n.pt")
    recipe["_merge_row"](rows, "AlphaBPP network, greedy (D)", a, {"utilization": 0.73}, "c4")
    rows = recipe["_drop_cell"](rows, "AlphaBPP network", a, committed_only=True)
    assert [r["method"][-3:] for r in rows] == ["(B)", "(C)"]


def test_cell_results_names_alphabpp_only_after_the_search_loop_and_rebuilds_the_command():
    recipe = _cell_results()
    rl = {"init_network": "a.pt", "rl_stage": True}
    assert recipe["network_label"](rl).startswith("Trained network alone, greedy (supervised")
    assert recipe["network_label"](rl).endswith("; rlpack, 64x6 nets, CPU)")  # rows before the size
    assert recipe["network_label"]({**rl, "net": "128x6"}).endswith("; rlpack, 128x6 nets, CPU)")
    reads = recipe["net_reads"]({"network": {"net_config": {"score_planes": "best", "score_prior": 16.0}}})
    assert recipe["network_label"]({**rl, "reads": reads}).endswith(
        "; rlpack, 64x6 nets reading best's ranking (16 x it on the logits), CPU)")
    search = {"init_network": "a.pt", "search_updates": 40, "earlier": {"rl_stage": True},
              "search_oracle": True}
    assert recipe["network_label"](search).startswith(
        "AlphaBPP network, greedy (supervised + self-critical RL + search loop (oracle search)")
    search.update(search_oracle=False, item_model="training")
    assert "search loop (non-oracle search, unseen items from the data set's training" in (
        recipe["network_label"](search))
    cfg = {**cell_config("cut1_k0_b1"), "init_network": "a.pt", "lr": 2e-4, "rl_iterations": 0,
           "pretrain_teacher": "", "iterations": 9999, "run_dir": "runs/x"}
    assert recipe["_command"](CELLS["cut1_k0_b1"], cfg) == (
        "python recipes/train.py --algo alphabpp --config recipes/configs/cells/cut1_k0_b1.yaml "
        "--pretrain-teacher '' --lr 0.0002 --rl-iterations 0 --init-network a.pt --run-dir runs/x")
    # run control stays out of the command, except what decides the exported weights and the RL step
    cfg.update(eval_every=7, threads=2, rl_average=0.99, rl_lr=1e-5)
    assert recipe["_command"](CELLS["cut1_k0_b1"], cfg) == (
        "python recipes/train.py --algo alphabpp --config recipes/configs/cells/cut1_k0_b1.yaml "
        "--pretrain-teacher '' --lr 0.0002 --rl-iterations 0 --rl-lr 1e-05 --init-network a.pt "
        "--rl-average 0.99 --run-dir runs/x")


def test_cell_results_counts_a_snapshots_training_up_to_its_own_frames(tmp_path):
    """A network_best.pt taken at 200 frames of a run that went on to 300 is credited
    with the minutes, updates and held-out points up to 200 only."""
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    scalars = tmp_path / "runs" / "x" / "csv" / "x" / "scalars"
    for metric, rows in (("time/iteration_s", [(100, 60), (200, 60), (300, 60)]),
                         ("rl/iterations", [(100, 1), (200, 2), (300, 3)]),
                         ("eval/utilization", [(200, 0.7), (300, 0.71)])):
        (scalars / metric).parent.mkdir(parents=True, exist_ok=True)
        (scalars / f"{metric}.csv").write_text("".join(f"{a},{b}\n" for a, b in rows))
    net = save_checkpoint(tmp_path / "n.pt", PackingNet(EnvShape((4, 4, 4)), "tiny"), frames=200,
                          config={**cell_config("cut1_k0_b1"), "run_dir": "runs/x"})
    summary = _cell_results()["training_summary"](CELLS["cut1_k0_b1"], net, tmp_path / "runs")
    assert (summary["minutes"], summary["rl_updates"], summary["held_out_curve"]) == (
        2.0, 2, [[200, 0.7]])


def test_cell_results_reads_the_minutes_from_the_network_file_when_the_logs_are_gone(tmp_path):
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    net = save_checkpoint(tmp_path / "n.pt", PackingNet(EnvShape((4, 4, 4)), "tiny"), frames=200,
                          train_seconds=750.0, iterations=12,
                          config={**cell_config("cut1_k0_b1"), "run_dir": "runs/gone"})
    summary = _cell_results()["training_summary"](CELLS["cut1_k0_b1"], net, tmp_path / "runs")
    assert summary["minutes"] == 12.5 and summary["minutes_from"] == "network file"
    assert "held_out_curve" not in summary


def test_cell_results_reads_a_continued_networks_lineage_from_its_file(tmp_path):
    """The logs of both runs gone: the minutes of each come from the file's ``earlier``."""
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    cell = CELLS["cut2_k0_b3"]
    start = {"config": {**cell_config(cell.name), "run_dir": "runs/scratch"}, "frames": 10,
             "train_seconds": 3600.0}
    net = save_checkpoint(tmp_path / "net.pt", PackingNet(EnvShape((10, 10, 10), buffer_size=3), "tiny"),
                          train_seconds=600.0, frames=5, earlier=start,
                          config={**cell_config(cell.name), "run_dir": "runs/on",
                                  "init_network": "docs/results/networks/candidates/cut2_k0_b3.pt"})
    summary = _cell_results()["training_summary"](cell, net, tmp_path / "runs")
    assert summary["minutes"] == 10.0 and summary["earlier"]["minutes"] == 60.0
    assert summary["earlier"]["run_dir"] == "runs/scratch" and "--run-dir runs/scratch" in summary["earlier"]["command"]


def test_search_sweep_pairs_each_setting_with_the_network(capsys, tmp_path):
    """The sweep recipe runs the cell's search per setting on generated sequences and merges
    each setting's row into its results file (a rerun replaces, a new setting adds)."""
    import json
    import runpy

    ns = runpy.run_path(str(ROOT / "recipes" / "search_sweep.py"), run_name="recipe")
    out_file = tmp_path / "sweep.json"
    common = ["--cell", "rs_k0_b1", "--num", "1", "--simulations", "2", "--out", str(out_file)]
    ns["main"]([*common, "--set", "", "--set", "prior_temperature=2"])
    out = capsys.readouterr().out
    assert "rs_k0_b1 network alone" in out
    assert "[tables]:" in out and "[prior_temperature=2]:" in out and out.count("vs network") == 2
    ns["main"]([*common, "--set", "root_selection=halving,considered_actions=2"])
    rows = json.loads(out_file.read_text())["rows"]
    assert [r["setting"] for r in rows] == [
        {}, {"prior_temperature": 2}, {"root_selection": "halving", "considered_actions": 2}]
    ns["main"]([*common, "--set", ""])
    assert len(json.loads(out_file.read_text())["rows"]) == 3
    # a row of the network committed at that path before (another digest) is kept
    ns["record"](out_file, {**rows[0], "network_sha256": "an earlier network"})
    ns["main"]([*common, "--set", ""])
    assert len(json.loads(out_file.read_text())["rows"]) == 4
    assert ns["HELD_OUT_SEED"] not in (0, 1000003)  # neither training's seeds nor held-out's
    with pytest.raises(ValueError, match="KEY=VALUE"):
        ns["parse_setting"]("q_scale")



def test_generated_check_pairs_each_cells_network_with_best_and_merges_rows(capsys, tmp_path):
    """The larger second set: each cell's committed network against ``best`` on generated
    sequences, one merged row per cell, sequences and network (a rerun replaces)."""
    import json
    import runpy

    ns = runpy.run_path(str(ROOT / "recipes" / "generated_check.py"), run_name="recipe")
    out_file = tmp_path / "check.json"
    ns["main"](["--cells", "rs_k0_b1", "cut2_k0_b3", "--num", "3", "--out", str(out_file)])
    out = capsys.readouterr().out
    assert out.count("paired") == 2 and "3 generated rs, seed 91000011" in out
    rows = json.loads(out_file.read_text())["rows"]
    assert [r["cell"] for r in rows] == ["rs_k0_b1", "cut2_k0_b3"]
    d = rows[0]["network_minus_best"]
    assert d["sequences"] == 3 and d["wins"] + d["ties"] + d["losses"] == 3
    assert d["mean"] == pytest.approx(rows[0]["network_utilization"] - rows[0]["best_utilization"])
    ns["main"](["--cells", "rs_k0_b1", "--num", "3", "--out", str(out_file)])
    assert len(json.loads(out_file.read_text())["rows"]) == 2
    assert ns["SEED"] not in (0, 1000003)  # neither training's seeds nor held-out's
    with pytest.raises(SystemExit):
        ns["parse_args"](["--num", "1"])
    assert "--num must be at least 2" in capsys.readouterr().err

def _network_reading_no_ranking(tmp_path, name: str = "cut1_k0_b1"):
    """A cell and a small network file of its shape that reads no heuristic's ranking (the
    sweep's input), recorded as an RL run; the committed networks may all read one."""
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    cell = CELLS[name]
    shape = EnvShape((10, 10, 10), buffer_size=cell.buffer_size, rotations=cell.rotations)
    path = save_checkpoint(tmp_path / "plain.pt", PackingNet(shape, "tiny"), algorithm="alphabpp",
                           frames=12, train_seconds=3.5, config={"rl_iterations": 10})
    return cell, path


def test_score_prior_sweep_pairs_each_weight_with_best_and_the_network(capsys, tmp_path):
    """Weight 0 is the network itself (ties it on every sequence); each weight's row merges
    into the results file; a bad list of weights is refused by name."""
    import json
    import runpy

    ns = runpy.run_path(str(ROOT / "recipes" / "score_prior_sweep.py"), run_name="recipe")
    cell, plain = _network_reading_no_ranking(tmp_path)
    out_file, name = tmp_path / "priors.json", cell.name
    ns["main"](["--cell", name, "--network", str(plain), "--num", "2", "--priors", "0,1000",
                "--out", str(out_file)])
    out = capsys.readouterr().out
    assert f"{name} prior 0:" in out and f"{name} prior 1000:" in out
    rows = json.loads(out_file.read_text())["rows"]
    assert [r["score_prior"] for r in rows] == [0.0, 1000.0]
    assert rows[0]["blend_minus_network"]["ties"] == 2 and rows[0]["blend"] == rows[0]["network_alone"]
    assert rows[0]["network"] == str(plain)
    assert ns["HELD_OUT_SEED"] not in (0, 1000003)
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", name, "--network", str(plain), "--priors", "4,lots"])
    assert "--priors must be comma-separated numbers" in capsys.readouterr().err
    reading = next(c for c in CELLS if load_network(CELLS[c].network_path).config.score_planes)
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", reading, "--priors", "4"])
    assert f"--network {CELLS[reading].network_path} already reads 'best'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # another cell's shape
        ns["parse_args"](["--cell", "cut1_k0_b3", "--network", str(plain)])
    assert "--network for --cell cut1_k0_b3: checkpoint" in (err := capsys.readouterr().err)
    assert "is for buffer_size=1, the env has buffer_size=3" in err
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", name, "--network", str(tmp_path / "nowhere.pt")])
    assert "nowhere.pt: no such file" in capsys.readouterr().err


def test_cell_results_keeps_a_puct_and_a_halving_search_row_per_cell(tmp_path):
    """A halving search (or another item model) adds its own row; the PUCT row of the same
    network, and its command, stay; a new network drops every search row."""
    import json

    recipe = _cell_results()
    record = recipe["record"]
    record.__globals__.update(ROWS=tmp_path / "rows.json", STUDY=tmp_path / "study.json")
    part = {"network": {"utilization": 0.7, "packed_items": 20.0}, "network_minus_best": {"mean": 0.0}}
    search = {"simulations": 4, "item_model": "training", "result": {"utilization": 0.72},
              "search_minus_network": {"mean": 0.02}}
    base = {"cell": "cut2_k0_b1", "network": "n.pt", "network_sha256": "aa", "committed": True,
            "training": {"pretrain_teacher": "best", "rl_stage": True}, "test": part, "further": part}
    record({**base, "search": {**search, "setting": {}}}, "cmd-puct")
    record({**base, "search_halving": {**search, "setting": recipe["HALVING"]}}, "cmd-halving")
    # another item model is a row of its own too: the tables' PUCT row stays
    record({**base, "search_tails": {**search, "item_model": "tails", "setting": {}}}, "cmd-tails")
    rows = json.loads((tmp_path / "rows.json").read_text())["rows"]
    searches = {("halving" if "halving" in r["method"] else "tails" if "tails" in r["method"]
                 else "puct"): r["commands"]["cut2"]
                for r in rows if r["method"].startswith("Non-oracle MCTS")}
    assert searches == {"puct": "cmd-puct", "halving": "cmd-halving", "tails": "cmd-tails"}
    study = json.loads((tmp_path / "study.json").read_text())["cells"]["cut2_k0_b1"]
    assert {"search", "search_halving", "search_tails"} <= set(study)
    record({**base, "network_sha256": "bb"}, "cmd-new-network")
    rows = json.loads((tmp_path / "rows.json").read_text())["rows"]
    assert not [r for r in rows if r["method"].startswith("Non-oracle MCTS")]


def test_a_cells_own_halving_setting_overrides_the_tables_and_names_its_row():
    recipe = _cell_results()
    search_setting = recipe["search_setting"]
    assert search_setting("puct", "rs_k0_b1") == {}
    search_setting.__globals__["HALVING_BY_CELL"] = {"rs_k0_b1": {"q_scale": 300.0}}
    setting = search_setting("halving", "rs_k0_b1")
    assert setting == {**recipe["HALVING"], "q_scale": 300.0}
    assert search_setting("halving", "cut2_k0_b1") == recipe["HALVING"]
    label = recipe["search_label"]({"simulations": 100, "item_model": "training", "setting": setting})
    assert "(m=4, q_scale 300)" in label
    with pytest.raises(ValueError, match="root_selection is one of"):
        search_setting("gumbel", "rs_k0_b1")


def test_value_leaf_rows_have_their_own_kind_and_a_value_file_of_the_cells_network(tmp_path):
    """A value-leaf search is a row kind of its own (a rollout row's prefix and suffix do not
    match it, so neither drops the other), named as such; its value file must have been
    fitted to the network scored."""
    from rlpack.models import EnvShape, PackingNet, save_checkpoint

    recipe = _cell_results()
    kinds = {key: (prefix, suffix) for key, prefix, suffix in recipe["search_kinds"]()}
    assert {"search", "search_value", "search_halving_value", "search_value_tails"} <= set(kinds)
    rollout_prefix, suffix = kinds["search"]
    assert not kinds["search_value"][0].startswith(rollout_prefix)
    assert not kinds["search_halving_value"][0].startswith(kinds["search_halving"][0])
    label = recipe["search_label"]({"simulations": 100, "item_model": "training", "setting": {},
                                    "leaf_eval": "utilization"})
    assert label.startswith(kinds["search_value"][0]) and label.endswith(suffix)
    assert not kinds["search_mixed"][0].startswith(rollout_prefix)  # mixed leaves: a kind of their own
    assert not kinds["search_mixed"][0].startswith(kinds["search_value"][0])
    label = recipe["search_label"]({"simulations": 100, "item_model": "training", "setting": {},
                                    "leaf_eval": "mixed", "leaf_mix": 0.5})
    assert label.startswith(kinds["search_mixed"][0]) and "half by a greedy rollout" in label
    cell = recipe["CELLS"]["rs_k0_b1"]
    net = save_checkpoint(tmp_path / "net.pt", PackingNet(EnvShape((10, 10, 10)), "tiny"))
    value_file = recipe["value_file"]
    value_file.__globals__["VALUE_DIR"] = tmp_path
    with pytest.raises(FileNotFoundError, match="fit_value.py --cell rs_k0_b1"):
        value_file(cell, net)
    save_checkpoint(tmp_path / "rs_k0_b1.pt", PackingNet(EnvShape((10, 10, 10)), "tiny"),
                    value_target="final_utilization", fitted_from_sha256="another network")
    with pytest.raises(ValueError, match="fitted to another network"):
        value_file(cell, net)
    save_checkpoint(tmp_path / "rs_k0_b1.pt", PackingNet(EnvShape((10, 10, 10)), "tiny"),
                    value_target="final_utilization", fitted_from_sha256=recipe["file_digest"](net))
    assert value_file(cell, net) == tmp_path / "rs_k0_b1.pt"


def test_adopting_a_candidate_keeps_the_replaced_network_and_repoints_its_start(tmp_path):
    import runpy

    from rlpack.models import EnvShape, PackingNet, load_checkpoint, save_checkpoint

    adopt = runpy.run_path(str(ROOT / "recipes" / "adopt_network.py"), run_name="recipe")["adopt"]
    cell, networks = CELLS["cut1_k1_b1"], tmp_path / "networks"
    committed = networks / "cut1_k1_b1.pt"
    shape = EnvShape((4, 4, 4), buffer_size=1, rotations=1)
    torch.manual_seed(0)
    save_checkpoint(committed, PackingNet(shape, "tiny"), config={"run_dir": "runs/a"})
    old = committed.read_bytes()
    wrong = save_checkpoint(tmp_path / "b3.pt", PackingNet(EnvShape((4, 4, 4), buffer_size=3), "tiny"))
    with pytest.raises(ValueError, match="buffer_size=3"):
        adopt(cell, wrong, networks)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        adopt(cell, tmp_path / "missing.pt", networks)
    assert committed.read_bytes() == old and not (networks / "history").exists()
    new_net = PackingNet(shape, "tiny")
    candidate = save_checkpoint(networks / "candidates" / "cut1_k1_b1.pt", new_net,
                                config={"init_network": str(committed), "run_dir": "runs/b"})
    history = adopt(cell, candidate, networks)
    assert history == networks / "history" / "cut1_k1_b1_v1.pt" and history.read_bytes() == old
    assert not candidate.exists()  # an adopted candidate leaves the candidates folder
    adopted = load_checkpoint(committed)
    assert adopted["config"] == {"init_network": str(history), "run_dir": "runs/b"}
    assert all(torch.equal(load_network(committed).state_dict()[k], v)
               for k, v in new_net.state_dict().items())
    other = save_checkpoint(tmp_path / "c.pt", PackingNet(shape, "tiny"), config={"init_network": "x.pt"})
    assert adopt(cell, other, networks).name == "cut1_k1_b1_v2.pt" and other.exists()
    assert load_checkpoint(committed)["config"]["init_network"] == "x.pt"  # another start stays


def test_a_candidate_over_the_size_limit_is_refused_until_written_compact(tmp_path):
    import runpy

    from rlpack.models import EnvShape, PackingNet, load_checkpoint, save_checkpoint

    recipe = runpy.run_path(str(ROOT / "recipes" / "adopt_network.py"), run_name="recipe")
    cell, networks = CELLS["cut2_k1_b1"], tmp_path / "networks"
    shape = EnvShape((4, 4, 4), buffer_size=1, rotations=1)
    save_checkpoint(networks / "cut2_k1_b1.pt", PackingNet(shape, "tiny"))
    big = save_checkpoint(tmp_path / "big.pt", PackingNet(shape, "tiny"), config={"seed": 5})
    limit = big.stat().st_size - 1
    with pytest.raises(ValueError, match="--compact-to"):
        recipe["adopt"](cell, big, networks, max_bytes=limit)
    assert not (networks / "history").exists()
    small = tmp_path / "small.pt"
    recipe["main"](["--compact-to", str(small), str(big)])
    data = load_checkpoint(small)
    assert data["config"] == {"seed": 5} and data["network"]["policy_only"]
    assert small.stat().st_size < limit / 2
    recipe["adopt"](cell, small, networks, max_bytes=limit)
    assert load_network(networks / "cut2_k1_b1.pt").value_missing == "policy-only"


def test_cell_results_refuses_a_worker_count_below_one(capsys):
    with pytest.raises(SystemExit):
        _cell_results()["main"](["--cells", "cut1_k0_b1", "--workers", "0"])
    assert "--workers must be >= 1, got 0" in capsys.readouterr().err


def test_cell_results_rescoring_the_same_network_keeps_what_earlier_logs_told():
    """Adding a search row re-reads the network's training: the earlier run's summary read
    from its logs (RL updates, curve) is kept, not replaced by the file's thinner record."""
    carried = _cell_results()["carried_training"]
    old = {"network_sha256": "n1", "training": {"minutes": 5.0, "earlier": {"rl_updates": 500}}}
    now = {"minutes": 5.0, "earlier": {"minutes": 75.4, "minutes_from": "network file"}}
    assert carried(now, old, "n1", "s0")["earlier"] == {"rl_updates": 500}
    assert carried({"minutes_from": "network file"}, old, "n1", None) == old["training"]  # logs gone
    assert carried({"minutes": 1.0}, old, "n2", "n1")["earlier"] == old["training"]  # continued
    assert carried({"minutes": 1.0}, old, "n2", "n0") == {"minutes": 1.0}  # unrelated


def test_a_written_blend_is_the_swept_network_and_says_how_it_was_made(capsys, tmp_path):
    """``score_prior_sweep.py --write`` writes the weight's blend (the weights the sweep
    plays) with the committed network's record as ``earlier`` and its own command, so the
    rows of an adopted blend name both; it takes one weight only."""
    import runpy

    ns = runpy.run_path(str(ROOT / "recipes" / "score_prior_sweep.py"), run_name="recipe")
    (cell, plain), path = _network_reading_no_ranking(tmp_path), tmp_path / "blend.pt"
    ns["main"](["--cell", cell.name, "--network", str(plain), "--priors", "4", "--write", str(path)])
    assert f"wrote {path}" in capsys.readouterr().out
    blend, swept = load_network(path), load_network(plain).with_score_planes("best", prior=4)
    assert blend.config == swept.config
    assert all(torch.equal(a, b) for a, b in zip(blend.state_dict().values(), swept.state_dict().values()))
    summary = _cell_results()["record_summary"](cell, torch.load(path, weights_only=False))
    assert summary["command"] == (f"python recipes/score_prior_sweep.py --cell {cell.name} --priors 4 "
                                  f"--network {plain} --write {path}")
    assert summary["init_network"] == str(plain) and summary["frames"] == 0
    assert summary["earlier"]["rl_stage"] and "4 x it on the logits" in summary["reads"]
    with pytest.raises(SystemExit):
        ns["parse_args"](["--cell", cell.name, "--network", str(plain), "--priors", "4,8",
                          "--write", str(path)])
    assert "--write takes one weight" in capsys.readouterr().err


def test_an_empty_out_flag_means_no_results_file(tmp_path, monkeypatch, capsys):
    """``--out ''`` switches the results file off (``pathlib.Path('')`` would be the folder
    ``.``); the recipes' sweeps and the ranking benchmark share ``rlpack.cli.optional_path``."""
    import doctest
    import runpy

    from rlpack import cli

    assert doctest.testmod(cli).failed == 0
    ns = runpy.run_path(str(ROOT / "recipes" / "score_prior_sweep.py"), run_name="recipe")
    (tmp_path / "net").mkdir()
    cell, plain = _network_reading_no_ranking(tmp_path / "net")
    assert ns["parse_args"](["--cell", cell.name, "--network", str(plain), "--out", ""]).out is None
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    from rlpack.bench import ranking

    ranking.main(["--quick", "--skip-search", "--out", ""])
    assert "wrote" not in capsys.readouterr().out and not list((tmp_path / "cwd").iterdir())


def test_search_further_pairs_the_search_with_the_network_on_the_further_sequences(tmp_path):
    """``--search-further`` runs the search on the further sequences too, paired with the
    network alone there; the row stays the test sequences' (fakes stand in for evaluation)."""
    import types

    recipe = _cell_results()
    scored = []

    def fake_evaluate(policy, data, policy_kwargs=None, **env):
        scored.append((policy, data.first))
        level = {"network": 0.70, "best": 0.68, "mcts": 0.72}[policy] + data.first / 1e4
        return types.SimpleNamespace(summary=lambda: {"episodes": data.num,
                                                      "mean": {"utilization": level, "packed_items": 20.0},
                                                      "stderr": {"utilization": 0.01}}, wall_time=1.0,
                                     level=level)

    score_cell = recipe["score_cell"]
    score_cell.__globals__.update(
        STUDY=tmp_path / "study.json",
        load_dataset=lambda name, first, num: types.SimpleNamespace(first=first, num=num),
        evaluate=fake_evaluate,
        evaluate_split=lambda policy, data, workers, **kw: fake_evaluate(policy, data, **kw),
        paired_difference=lambda a, b: {"mean": a.level - b.level, "stderr": 0.0})
    cell = recipe["CELLS"]["cut2_k0_b1"]
    out = score_cell(cell, 4, tmp_path, search_further=True)
    assert ("mcts", 1) in scored and ("mcts", 101) in scored
    assert out["search"]["search_minus_network"]["mean"] == pytest.approx(0.02)
    further = out["search"]["further"]
    assert further["sequences"] == out["further"]["sequences"] == "zhao:cut2 101..300"
    assert further["search_minus_network"]["mean"] == pytest.approx(0.02)
    scored.clear()
    assert "further" not in score_cell(cell, 4, tmp_path)["search"]
    assert ("mcts", 101) not in scored


def test_reuse_test_runs_only_the_further_search_of_the_same_search_and_keeps_its_row(tmp_path):
    """``--reuse-test`` takes the test sequences' search from the study file (same network,
    budget and setting, else a named error), runs only the further sequences, and leaves the
    row and its command as the run that made them."""
    import json
    import types

    recipe = _cell_results()
    scored = []

    def fake_evaluate(policy, data, policy_kwargs=None, **env):
        scored.append((policy, data.first))
        level = {"network": 0.70, "best": 0.68, "mcts": 0.72}[policy]
        return types.SimpleNamespace(summary=lambda: {"episodes": data.num,
                                                      "mean": {"utilization": level, "packed_items": 20.0},
                                                      "stderr": {"utilization": 0.01}}, wall_time=1.0,
                                     level=level)

    score_cell, record = recipe["score_cell"], recipe["record"]
    score_cell.__globals__.update(
        STUDY=tmp_path / "study.json", ROWS=tmp_path / "rows.json",
        load_dataset=lambda name, first, num: types.SimpleNamespace(first=first, num=num),
        evaluate=fake_evaluate,
        evaluate_split=lambda policy, data, workers, **kw: fake_evaluate(policy, data, **kw),
        paired_difference=lambda a, b: {"mean": a.level - b.level, "stderr": 0.0})
    cell = recipe["CELLS"]["cut2_k0_b1"]
    with pytest.raises(ValueError, match="no 'search' search of this network"):
        score_cell(cell, 4, tmp_path, search_further=True, reuse_test=True)
    record(score_cell(cell, 4, tmp_path), "cmd-row")
    scored.clear()
    with pytest.raises(ValueError, match="differs in simulations"):
        score_cell(cell, 8, tmp_path, search_further=True, reuse_test=True)
    out = score_cell(cell, 4, tmp_path, search_further=True, reuse_test=True)
    assert ("mcts", 1) not in scored and ("mcts", 101) in scored
    assert out["search"]["search_minus_network"]["mean"] == pytest.approx(0.02)
    assert out["search"]["further"]["search_minus_network"]["mean"] == pytest.approx(0.02)
    record(out, "cmd-further")
    rows = json.loads((tmp_path / "rows.json").read_text())["rows"]
    assert [r["commands"]["cut2"] for r in rows if r["method"].startswith("Non-oracle MCTS")] == ["cmd-row"]
    study = json.loads((tmp_path / "study.json").read_text())["cells"]["cut2_k0_b1"]
    assert "further" in study["search"] and "reused" not in study


def test_cell_results_refuses_search_further_without_a_search(capsys):
    with pytest.raises(SystemExit):
        _cell_results()["main"](["--cells", "rs_k0_b1", "--search-further"])
    assert "--search-further needs --simulations" in capsys.readouterr().err


def test_cell_results_refuses_reuse_test_without_search_further(capsys):
    with pytest.raises(SystemExit):
        _cell_results()["main"](["--cells", "rs_k0_b1", "--simulations", "4", "--reuse-test"])
    assert "--reuse-test needs --search-further" in capsys.readouterr().err
