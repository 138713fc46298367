"""AlphaBPP on a tiny config: targets, replay augmentation, training, checkpoints and resume."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import torch
from tensordict import TensorDict

from rlpack.algorithms import ALGORITHMS
from rlpack.algorithms.alphabpp import AlphaBPP, AlphaBPPConfig, EpisodeAssembler
from rlpack.envs import PackingEnv, core
from rlpack.models import NetworkPolicy, load_network, observation_keys
from rlpack.policies import make_policy
from rlpack.training import load_checkpoint
from rlpack.training.loop import train

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(bin_size=(4, 4, 4), size_range=(1, 2), data="cut1", eval_data="cut1", num_envs=4,
            net_width=8, net_depth=2, simulations=4, steps_per_iteration=2, batch_size=32,
            min_replay=32, updates_per_iteration=4, replay_size=4096, eval_num=4,
            eval_every=0, wandb="disabled", progress=False,
            precision="float32")  # machine-independent numbers; the fast path has its own tests


def tiny(**overrides) -> AlphaBPPConfig:
    return AlphaBPPConfig(**{**TINY, **overrides})


def _batch(traj, done, volume, baseline):
    """A fake collected batch ``[1, T]`` (what the assembler reads)."""
    T = len(traj)
    return TensorDict({
        "height_map": torch.arange(T).reshape(1, T, 1, 1).expand(1, T, 2, 2).clone(),
        "episode_baseline": torch.tensor([baseline], dtype=torch.float32),
        ("collector", "traj_ids"): torch.tensor([traj]),
        ("next", "done"): torch.tensor([done])[..., None],
        ("next", "packed_volume"): torch.tensor([volume]),
        ("next", "packed_items"): torch.tensor([volume]),
    }, batch_size=[1, T])


def test_assembler_labels_episodes_across_batches():
    asm = EpisodeAssembler(["height_map"], bin_volume=8, z_scale=2.0)
    # trajectory 3 starts in batch 1 and ends in batch 2; trajectory 4 starts in batch 2
    steps, episodes = asm.add(_batch([3, 3], [False, False], [1, 2], [5.0, 5.0]))
    assert steps.shape[0] == 0 and episodes.shape[0] == 0 and asm.pending.shape[0] == 2
    steps, episodes = asm.add(_batch([3, 4], [True, False], [4, 1], [5.0, 2.5]))
    assert episodes["return"].tolist() == [5.0] and episodes["baseline"].tolist() == [5.0]
    assert steps["height_map"][:, 0, 0].tolist() == [0, 1, 0]  # the 3 steps of trajectory 3
    assert steps["z"].tolist() == [0.0, 0.0, 0.0] and asm.pending.shape[0] == 1
    steps, _ = asm.add(_batch([4], [True], [8], [2.5]))
    # trajectory 4's two steps: R = 10 * 8 / 8 = 10, baseline 2.5: z = clamp(2 * 7.5 / 10) = 1
    assert steps["z"].tolist() == [1.0, 1.0] and steps["advantage"].tolist() == [7.5, 7.5]
    assert asm.pending.shape[0] == 0


@pytest.mark.parametrize("augment", [True, False])
def test_replay_holds_8x_the_written_samples(augment):
    algo = AlphaBPP(tiny(augment=augment, updates_per_iteration=0, keep_episodes="all"))
    for i in range(8):
        algo.iteration(i)
    assert algo.samples_written > 0
    assert len(algo.replay) == (8 if augment else 1) * algo.samples_written
    stored = algo.replay.storage[: len(algo.replay)]
    # every image is a consistent state: its mask is the env's mask of its height map and item
    sizes = core.orient(stored["buffer"].long(), 0).flatten(1, 2)
    mask = core.feasible_mask(stored["height_map"].long(), sizes, 4, "paper", "torch").flatten(1)
    assert torch.equal(mask, stored["action_mask"])
    # and keeps the MCTS policy on feasible actions, summing to one
    assert not (stored["mcts_policy"] > 0)[~stored["action_mask"]].any()
    assert torch.allclose(stored["mcts_policy"].sum(-1), torch.ones(len(algo.replay)))
    assert stored["z"].abs().max() <= 1.0


def test_episode_baseline_is_carried_and_renewed():
    algo = AlphaBPP(tiny(steps_per_iteration=40, updates_per_iteration=0))
    batch = next(algo._batches).reshape(-1)
    traj = batch["collector", "traj_ids"]
    base = batch["episode_baseline"]
    for t in traj.unique():  # one baseline per episode, > 0 (the greedy net packs something)
        assert base[traj == t].unique().numel() == 1
    assert (base > 0).all()
    assert traj.unique().numel() > algo.cfg.num_envs  # some rows reset and got a new baseline


def test_trains_and_loss_falls():
    # the loss on the first stored samples, before and after 12 more iterations (collect +
    # 8 updates each); without augmentation, whose 8x more images a width-8 net fits slower
    algo = AlphaBPP(tiny(updates_per_iteration=8, lr=3e-3, augment=False))
    i = 0
    while len(algo.replay) < algo.cfg.min_replay:
        algo.iteration(i)
        i += 1
    probe = algo.replay.storage[: len(algo.replay)].clone()

    def probe_loss() -> float:
        with torch.no_grad():
            out = algo.loss(probe.clone())
        return float(out["loss_value"] + out["loss_policy"])

    before = probe_loss()
    for j in range(i, i + 12):
        metrics = algo.iteration(j)
    after = probe_loss()
    assert after < before - 0.1, (before, after)
    assert {"loss_value", "loss_policy", "loss_l2", "simulations_per_s", "replay_size",
            "train/utilization", "train/baseline_utilization"} <= set(metrics)
    evaluation = algo.evaluate()
    assert 0 < evaluation["utilization"] <= 1


def test_checkpoint_resume_is_exact(tmp_path):
    straight = tiny(run_dir=str(tmp_path / "straight"), iterations=6, checkpoint_every=3)
    a = AlphaBPP(straight)
    train(a, straight)
    first = tiny(run_dir=str(tmp_path / "resumed"), iterations=3, checkpoint_every=3)
    train(AlphaBPP(first), first)
    second = dataclasses.replace(first, iterations=6, resume=True)
    b = AlphaBPP(second)
    train(b, second)
    assert b.frames == a.frames and b.updates == a.updates and len(b.replay) == len(a.replay)
    for (name, pa), pb in zip(a.net.state_dict().items(), b.net.state_dict().values()):
        assert torch.equal(pa, pb), name
    state = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")
    assert state["iteration"] == 6 and len(state["algo"]["replay"]["_storage"]["_storage"]) > 0
    # network.pt is what `recipes/evaluate.py --policy network --checkpoint` loads
    net = load_network(tmp_path / "resumed" / "network.pt")
    td = NetworkPolicy(net)(b.env.reset())
    assert td["action_mask"].gather(1, td["action"][:, None]).all()


SCRIPT_ARGS = ["--algo", "alphabpp", "--bin-size", "4", "4", "4", "--size-range", "1", "2",
               "--num-envs", "4", "--net-width", "8", "--net-depth", "2", "--simulations", "4",
               "--steps-per-iteration", "2", "--batch-size", "32", "--min-replay", "32",
               "--updates-per-iteration", "2", "--replay-size", "4096", "--eval-every", "0",
               "--checkpoint-every", "2", "--iterations", "30", "--wandb", "disabled",
               "--no-progress", "--resume"]


def test_sigkill_then_resume_reaches_same_step_count(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), *SCRIPT_ARGS, "--run-dir", str(run)]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    ckpt = run / "checkpoint.pt"
    deadline = time.time() + 600  # a wait, not a timing: on a loaded machine start-up is slow
    while time.time() < deadline:  # kill once a few checkpoints are down
        try:
            if ckpt.exists() and load_checkpoint(ckpt)["iteration"] >= 4:
                break
        except ValueError:  # being replaced right now: try again
            pass
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(ckpt)["iteration"]
    assert 4 <= saved < 30
    finished = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert finished.returncode == 0, finished.stderr[-2000:]
    state = load_checkpoint(ckpt)
    assert state["iteration"] == 30 and state["algorithm"] == "alphabpp"
    assert state["algo"]["counters"]["frames"] == 30 * 4 * 2


def test_config_errors_are_named():
    with pytest.raises(ValueError, match="keep_episodes"):
        tiny(keep_episodes="some")
    with pytest.raises(ValueError, match="search_baseline"):
        tiny(search_baseline="never")
    with pytest.raises(ValueError, match="eval_seed"):
        tiny(eval_seed=0, seed=0)
    assert ALGORITHMS["alphabpp"].config is AlphaBPPConfig


def test_two_workers_collect_and_sync_weights():
    """MultiSyncCollector: workers build their own planner; weight updates reach them."""
    algo = AlphaBPP(tiny(collector="multi", workers=2, simulations=1, updates_per_iteration=0))
    try:
        algo.iteration(0)
        with torch.no_grad():  # a flat prior: one simulation then picks the first feasible action
            algo.net.policy_head.weight.zero_()
            algo.net.policy_head.bias.zero_()
        algo.collector.update_policy_weights_()
        batch = next(algo._batches).reshape(-1)
        first = batch["action_mask"].float().argmax(-1)
        assert torch.equal(batch["action"], first)
    finally:
        algo.close()


def test_augmentation_figure(tmp_path):
    """recipes/plot.py's Fig. 4: runs with and without augmentation, one panel per data set."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("plot_recipe", ROOT / "recipes" / "plot.py")
    plot = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plot)
    runs = []
    for augment in (True, False):
        cfg = tiny(run_dir=str(tmp_path / f"aug{int(augment)}"), iterations=10, checkpoint_every=10,
                   augment=augment, updates_per_iteration=1, steps_per_iteration=4)
        train(AlphaBPP(cfg), cfg)
        runs.append(cfg.run_dir)
    out = plot.plot_augmentation({"cut1": tuple(runs)}, tmp_path / "fig" / "augmentation.png")
    assert out.stat().st_size > 1000


# ------------------------------------------------------------------ supervised warm start
def _agreement(net, data) -> float:
    from rlpack.models import masked_logits
    logits = masked_logits(net.policy_logits(data["height_map"], data["buffer"]), data["action_mask"])
    return float((logits.argmax(-1) == data["action"].reshape(-1)).float().mean())


def test_fit_policy_learns_the_teachers_moves():
    from rlpack.algorithms.imitation import fit_policy, teacher_steps
    from rlpack.envs import PackingEnv
    from rlpack.models import from_env
    from rlpack.policies import make_policy
    torch.manual_seed(0)
    env = PackingEnv(batch_size=8, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1", seed=3)
    data = teacher_steps(env, make_policy("first-fit", env), episodes=64, keys=["height_map", "buffer"])
    assert data.shape[0] >= 64 and data["action_mask"].gather(-1, data["action"].reshape(-1, 1)).all()
    net = from_env(env, "tiny")
    before = _agreement(net, data)
    metrics = fit_policy(net, data, epochs=20, batch_size=64, lr=3e-3,
                         generator=torch.Generator().manual_seed(0))
    after = _agreement(net, data)
    assert after > before + 0.3 and after > 0.7, (before, after)
    assert metrics["pretrain/samples"] == data.shape[0] and metrics["pretrain/accuracy"] > 0.5


def test_pretrain_runs_once_and_survives_a_checkpoint():
    cfg = tiny(pretrain_teacher="first-fit", pretrain_episodes=16, pretrain_epochs=1,
               updates_per_iteration=0)
    algo = AlphaBPP(cfg)
    first = algo.iteration(0)
    assert first["pretrain/samples"] > 0 and "pretrain/loss" not in algo.iteration(1)
    state = algo.state_dict()
    assert state["pretrained"] is True
    again = AlphaBPP(cfg)
    again.load_state_dict(state)
    assert "pretrain/loss" not in again.iteration(2)
    for a in (algo, again):
        a.close()


def test_teacher_labels_the_states_another_policy_reaches():
    """DAgger: the actor moves, the recorded action is the teacher's at that very state."""
    from rlpack.algorithms.imitation import TeacherLabels, teacher_steps
    from rlpack.envs import PackingEnv
    from rlpack.policies import make_policy
    env = PackingEnv(batch_size=4, bin_size=(4, 4, 4), size_range=(1, 2), buffer_size=2,
                     generator="cut1", seed=3)
    random, teacher = make_policy("random", env, seed=1), make_policy("first-fit", env)
    td = env.reset()
    labelled = TeacherLabels(random, teacher)(td.clone())
    assert torch.equal(labelled["teacher_action"], teacher(td.clone())["action"])
    assert torch.equal(labelled["action"], make_policy("random", env, seed=1)(td.clone())["action"])
    keys = ["height_map", "buffer"]
    data = teacher_steps(env, teacher, episodes=16, keys=keys, actor=make_policy("random", env, seed=1))
    assert data["action_mask"].gather(-1, data["action"].reshape(-1, 1)).all()
    assert sorted(data.keys()) == ["action", "action_mask", "buffer", "height_map"]


def test_pretrain_play_network_labels_the_networks_own_states():
    cfg = tiny(pretrain_teacher="first-fit", pretrain_play="network", pretrain_episodes=16,
               pretrain_epochs=1, updates_per_iteration=0)
    algo = AlphaBPP(cfg)
    assert algo.iteration(0)["pretrain/samples"] > 0
    algo.close()
    with pytest.raises(ValueError, match="pretrain_play"):
        tiny(pretrain_play="search")


def test_pretrain_teacher_must_be_a_heuristic():
    with pytest.raises(ValueError, match="pretrain_teacher"):
        tiny(pretrain_teacher="network")


def test_train_keeps_the_best_evaluated_network(tmp_path):
    cfg = tiny(run_dir=str(tmp_path / "run"), iterations=4, eval_every=1, checkpoint_every=2)
    algo = AlphaBPP(cfg)
    try:
        train(algo, cfg)
    finally:
        algo.close()
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert (tmp_path / "run" / "network_best.pt").is_file()
    assert 0 < state["best_eval"] <= 1
    assert load_network(tmp_path / "run" / "network_best.pt").config == algo.net.config


# ------------------------------------------------------------------ search options
def test_rollout_temperature_zero_is_greedy_and_item_model_training():
    algo = AlphaBPP(tiny(rollout_temperature=0.0, oracle=False, item_model="training"))
    mcts = algo.policy.mcts
    assert mcts.rollout_policy.sample is False and mcts.item_model.name.startswith("empirical")
    algo.close()
    with pytest.raises(ValueError, match="rollout_temperature"):
        tiny(rollout_temperature=-1.0)
    with pytest.raises(ValueError, match="item_model"):
        tiny(item_model="zipf")


def test_init_network_starts_from_a_saved_network(tmp_path):
    first = AlphaBPP(tiny(seed=1))
    first.export_network(tmp_path / "net.pt")
    second = AlphaBPP(tiny(seed=2, init_network=str(tmp_path / "net.pt")))
    for a, b in zip(first.net.state_dict().values(), second.net.state_dict().values()):
        assert torch.equal(a, b)
    for other in ({"net_width": 4}, {"net_depth": 3}):  # a wider or deeper start is named
        with pytest.raises(ValueError, match="init_network"):
            AlphaBPP(tiny(**other, init_network=str(tmp_path / "net.pt")))
    for a in (first, second):
        a.close()


def test_a_network_file_carries_the_record_of_the_network_its_run_started_from(tmp_path):
    """Lineage: a continued run's exports hold its start's config, frames and time as
    ``earlier``, and a continuation of that one nests it again."""
    from rlpack.algorithms.common import network_record

    first = AlphaBPP(tiny(seed=1, run_dir="runs/first"))
    first.export_network(tmp_path / "a.pt", train_seconds=60.0, iterations=3)
    second = AlphaBPP(tiny(seed=2, run_dir="runs/second", init_network=str(tmp_path / "a.pt")))
    second.export_network(tmp_path / "b.pt", train_seconds=30.0)
    third = AlphaBPP(tiny(seed=3, init_network=str(tmp_path / "b.pt")))
    third.export_network(tmp_path / "c.pt")
    record = network_record(tmp_path / "c.pt")
    assert record["earlier"]["train_seconds"] == 30.0
    assert record["earlier"]["config"]["run_dir"] == "runs/second"
    assert record["earlier"]["earlier"] == {k: v for k, v in network_record(tmp_path / "a.pt").items()}
    assert record["earlier"]["earlier"]["iterations"] == 3 and "earlier" not in network_record(tmp_path / "a.pt")
    for a in (first, second, third):
        a.close()


def test_init_network_from_another_bin_size_moves_the_policy(tmp_path):
    """A 4x4 network starts a 6x5 run: convolutions move, the linear value head is new."""
    first = AlphaBPP(tiny(seed=1))
    first.export_network(tmp_path / "net.pt")
    fresh = AlphaBPP(tiny(seed=2, bin_size=(6, 5, 4)))
    moved = AlphaBPP(tiny(seed=2, bin_size=(6, 5, 4), init_network=str(tmp_path / "net.pt")))
    source, target, own = (a.net.state_dict() for a in (first, moved, fresh))
    for key, value in target.items():
        expected = own[key] if key.startswith("value_head.") else source[key]
        assert torch.equal(value, expected), key
    assert moved.net.state_value(torch.zeros(6, 5), torch.ones(1, 3)).shape == (1,)
    for a in (first, fresh, moved):
        a.close()


def test_init_network_from_a_policy_only_file_keeps_its_own_value(tmp_path):
    from rlpack.models import save_checkpoint

    first = AlphaBPP(tiny(seed=1))
    save_checkpoint(tmp_path / "policy.pt", first.net.policy_only())
    fresh = AlphaBPP(tiny(seed=2))
    started = AlphaBPP(tiny(seed=2, init_network=str(tmp_path / "policy.pt")))
    source, target, own = (a.net.state_dict() for a in (first, started, fresh))
    for key, value in target.items():
        expected = own[key] if key.startswith(("value_head.", "value_trunk.")) else source[key]
        assert torch.equal(value, expected), key
    for a in (first, fresh, started):
        a.close()


def test_init_network_without_score_planes_gains_them_and_acts_as_it_did(tmp_path):
    first = AlphaBPP(tiny(seed=1))
    first.export_network(tmp_path / "net.pt")
    started = AlphaBPP(tiny(seed=2, net_score_planes="best", init_network=str(tmp_path / "net.pt")))
    assert started.net.config.score_planes == "best" and started.obs_keys[-1] == "action_mask"
    td = started.env.reset()
    obs = [td[k] for k in started.obs_keys]
    assert torch.allclose(started.net.policy_logits(*obs), first.net.policy_logits(*obs[:2]),
                          atol=1e-6)
    started.iteration(0)  # and it trains
    blended = AlphaBPP(tiny(seed=2, net_score_planes="best", net_score_prior=3.0,
                            init_network=str(tmp_path / "net.pt")))
    assert blended.net.config.score_prior == 3.0
    assert torch.allclose(blended.net.policy_logits(*obs),
                          first.net.policy_logits(*obs[:2]) + 3.0 * blended.net.planes(*obs)[0][:, -1:].flatten(1),
                          atol=1e-5)
    for a in (first, started, blended):
        a.close()


def test_init_network_of_a_narrower_net_grows_to_the_config_width_and_acts_as_it_did(tmp_path):
    first = AlphaBPP(tiny(seed=1))
    first.export_network(tmp_path / "net.pt")
    width = 2 * first.net.config.width
    started = AlphaBPP(tiny(seed=2, net_width=width, init_network=str(tmp_path / "net.pt")))
    assert started.net.config.width == width
    td = started.env.reset()
    obs = [td[k] for k in started.obs_keys]
    assert torch.allclose(started.net.policy_logits(*obs), first.net.policy_logits(*obs), atol=1e-5)
    started.iteration(0)  # and it trains
    for a in (first, started):
        a.close()


def test_play_network_acts_greedily_and_keeps_the_search_targets():
    from rlpack.models import masked_logits
    algo = AlphaBPP(tiny(play="network", simulations=8))
    td = algo.env.reset()
    out = algo.policy(td.clone())
    greedy = masked_logits(algo.net.policy_logits(td["height_map"], td["buffer"]), td["action_mask"])
    assert torch.equal(out["action"], greedy.argmax(-1))
    assert torch.allclose(out["mcts_policy"].sum(-1), torch.ones(td.shape[0]))
    algo.iteration(0)
    algo.close()
    with pytest.raises(ValueError, match="play"):
        tiny(play="oracle")


def test_halving_search_with_a_one_hot_target_labels_its_own_move():
    """The search loop with the tables' search (halving at the root, non-oracle, unseen
    items continuing training sequences) and the sharp target: mcts_policy is one-hot on
    the search's move, at the states the greedy network reaches."""
    algo = AlphaBPP(tiny(play="network", simulations=8, oracle=False, search_baseline="step",
                         item_model="tails", root_selection="halving", considered_actions=2,
                         policy_target="action"))
    assert algo.policy.mcts.root_selection == "halving" and algo.policy.target == "action"
    assert algo.policy.mcts.item_model.name == "tails:cut1 training sequences"
    td = algo.env.reset()
    out = algo.policy(td.clone())
    target = out["mcts_policy"]
    assert torch.equal(target.sum(-1), torch.ones(td.shape[0]))
    assert torch.equal(target.max(-1).values, torch.ones(td.shape[0]))  # one-hot
    assert td["action_mask"].gather(-1, target.argmax(-1, keepdim=True)).all()
    algo.iteration(0)
    algo.close()
    for bad in (dict(policy_target="counts"), dict(root_selection="gumbel"),
                dict(item_model="oracle"), dict(considered_actions=0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            tiny(**bad)


def test_mask_plane_nets_run_every_stage_and_round_trip(tmp_path):
    """NetConfig(mask_planes=True) through the supervised, RL and search stages, a
    checkpoint, and the evaluation recipe's network policy (feasible moves only)."""
    cfg = tiny(net_mask_planes=True, pretrain_teacher="first-fit", pretrain_episodes=8,
               pretrain_epochs=1, rl_iterations=1, rl_sequences=2, rl_samples=2,
               updates_per_iteration=1, min_replay=8, batch_size=8)
    algo = AlphaBPP(cfg)
    try:
        assert "action_mask" in observation_keys(algo.net)
        for i in range(3):  # warm start + RL update, then a search iteration
            metrics = algo.iteration(i)
        assert any(k.startswith("loss") or k.startswith("train") for k in metrics)
        algo.export_network(tmp_path / "net.pt")
    finally:
        algo.close()
    net = load_network(tmp_path / "net.pt")
    assert net.config.mask_planes
    env = PackingEnv(batch_size=3, bin_size=(4, 4, 4), size_range=(1, 2), generator="cut1", seed=3)
    td = env.rollout(100, make_policy("network", env, checkpoint=str(tmp_path / "net.pt")),
                     break_when_all_done=True)
    live = ~td["done"].squeeze(-1)
    assert td["action_mask"].gather(-1, td["action"][..., None]).squeeze(-1)[live].all()
