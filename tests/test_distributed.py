"""Distributed collection and evaluation on a local Ray runtime (rlpack.distributed).

Ray is the optional extra ``.[ray]``; the tests that need it are skipped (saying so)
only when it is not installed. They share one local runtime, ``ray.init(num_cpus=2)``,
started here and shut down at the end of the module.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
import time

import pytest
import torch

from rlpack import distributed
from rlpack.algorithms import ALGORITHMS, make_algorithm
from rlpack.distributed import RayNotInstalledError, WorkerLostError
from rlpack.distributed.collector import GENERATOR_STREAM_STRIDE, HIDDEN_KEYS, worker_stream_start
from rlpack.distributed.evaluation import split_dataset
from rlpack.envs import PackingEnv
from rlpack.evaluation import evaluate, load_dataset
from rlpack.training import load_checkpoint
from rlpack.training.loop import train

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(bin_size=(4, 4, 4), size_range=(1, 2), data="cut1", eval_data="cut1", num_envs=4,
            net_width=8, net_depth=2, eval_num=2, eval_every=0, wandb="disabled", progress=False,
            checkpoint_every=1)
ALPHABPP = dict(simulations=4, steps_per_iteration=2, batch_size=32, min_replay=32,
                updates_per_iteration=2, replay_size=4096, precision="float32")
needs_ray = pytest.mark.skipif(not distributed.ray_available(),
                               reason="Ray is not installed (the optional extra: pip install '.[ray]')")


def config(algo: str, run_dir: pathlib.Path, **overrides):
    extra = ALPHABPP if algo == "alphabpp" else {}
    return ALGORITHMS[algo].config(**{**TINY, **extra, "run_dir": str(run_dir), **overrides})


@pytest.fixture(scope="module")
def local_ray():
    import ray

    # the package's local runtime: workers at the caller's priority (Ray's default is nice 15)
    ray.init(**{**distributed.local_runtime_config("", 2), "num_cpus": 2, "log_to_driver": False})
    yield ray
    ray.shutdown()


@needs_ray
def test_local_runtime_workers_run_at_the_callers_priority(local_ray):
    assert local_ray.get(local_ray.remote(lambda: os.nice(0)).remote()) == os.nice(0)


def recording(algo) -> list:
    """Keep every batch the algorithm's collector hands it (the training is unchanged)."""
    seen, inner = [], algo._batches
    algo._batches = (seen.append(batch) or batch for batch in inner)
    return seen


def run(cfg) -> tuple[dict, list, int]:
    """Train ``cfg`` (a new algorithm: resumes when ``cfg.resume``); the final network, the
    batches collected and the frame count."""
    algo = make_algorithm(type(cfg).__name__.removesuffix("Config").lower(), cfg)
    batches = recording(algo)
    try:
        train(algo, cfg)
        return {k: v.clone() for k, v in algo.net.state_dict().items()}, batches, algo.frames
    finally:
        algo.close()


# ------------------------------------------------------------------ no Ray needed
def test_collector_fields_are_checked():
    with pytest.raises(ValueError, match="collector 'multi' or 'ray' for workers > 1"):
        config("acktr", "runs/x", workers=2)
    with pytest.raises(ValueError, match="num_envs divisible by workers"):
        config("alphabpp", "runs/x", collector="ray", workers=3)
    with pytest.raises(ValueError, match="collector in"):
        config("ppo", "runs/x", collector="spark")
    with pytest.raises(ValueError, match="collector 'ray' for ray_address"):
        config("a2c", "runs/x", ray_address="auto")
    with pytest.raises(ValueError, match="collector 'ray' for prefetch"):
        config("acktr", "runs/x", collector="multi", workers=2, prefetch=True)


def test_without_ray_the_error_says_how_to_install(monkeypatch, tmp_path):
    monkeypatch.setattr(distributed, "ray_available", lambda: False)
    with pytest.raises(RayNotInstalledError, match=r"pip install '\.\[ray\]'"):
        make_algorithm("acktr", config("acktr", tmp_path, collector="ray", workers=2))
    with pytest.raises(RayNotInstalledError, match="not installed"):
        distributed.evaluate_split("best", load_dataset("cut1", num=2), 2)
    # one worker and no cluster: nothing to split, evaluated here without Ray
    one = distributed.evaluate_split("best", load_dataset("cut1", num=2), 1)
    assert torch.equal(one.utilization, evaluate("best", load_dataset("cut1", num=2)).utilization)


def test_worker_streams_are_disjoint_blocks():
    gen = PackingEnv(batch_size=1, bin_size=(4, 4, 4), size_range=(1, 2), generator="rs").source
    assert [worker_stream_start(gen, w, 3) for w in range(3)] == [0, GENERATOR_STREAM_STRIDE,
                                                                   2 * GENERATOR_STREAM_STRIDE]
    fixed = PackingEnv(batch_size=1, bin_size=(4, 4, 4), sequences=[[[1, 1, 1]]] * 10).source
    assert [worker_stream_start(fixed, w, 3) for w in range(3)] == [0, 3, 6]
    with pytest.raises(ValueError, match="worker 3 of 3"):
        worker_stream_start(gen, 3, 3)


def test_split_dataset_keeps_order_and_covers_every_sequence():
    data = load_dataset("cut1", first=1, num=7)
    parts = split_dataset(data, 3)
    assert [p.indices for p in parts] == [[1, 2, 3], [4, 5], [6, 7]]
    assert [len(p) for p in split_dataset(data, 10)] == [1] * 7


def test_multi_collector_for_actor_critic(tmp_path):
    """acktr on a MultiSyncCollector of 2 processes: frames, disjoint worker streams."""
    cfg = config("acktr", tmp_path, collector="multi", workers=2, iterations=1)
    _, batches, _ = run(cfg)
    ids = batches[0].get("sequence_id")
    assert batches[0].shape == (4, 5)
    assert set(ids[:2].reshape(-1).tolist()).isdisjoint(ids[2:].reshape(-1).tolist())


# ------------------------------------------------------------------ on a local Ray
def check_two_worker_batches(batches: list, rows: int) -> None:
    """Rows 0..rows/2 are worker 0's (stream from 0), the rest worker 1's (from 2**40)."""
    half = rows // 2
    for batch in batches:
        ids = batch.get("sequence_id")
        assert batch.shape[0] == rows
        assert bool((ids[:half] < GENERATOR_STREAM_STRIDE).all())
        assert bool((ids[half:] >= GENERATOR_STREAM_STRIDE).all())
        traj = batch.get(("collector", "traj_ids"))
        assert set(traj[:half].reshape(-1).tolist()).isdisjoint(traj[half:].reshape(-1).tolist())


@needs_ray
@pytest.mark.parametrize("algo", ["acktr", "alphabpp"])
def test_two_ray_workers_train_and_resume_exactly(algo, tmp_path, local_ray):
    """2 iterations on 2 Ray workers; the same run stopped after 1 and resumed ends equal."""
    cfg = config(algo, tmp_path / "straight", collector="ray", workers=2, iterations=2)
    net, batches, frames = run(cfg)
    per_batch = 4 * (5 if algo == "acktr" else 2)  # num_envs x rollout_steps / steps_per_iteration
    assert len(batches) == 2 and all(b.numel() == per_batch for b in batches)
    assert frames == 2 * per_batch
    check_two_worker_batches(batches, rows=4)
    assert not any(key in batches[0].keys(True) for key in HIDDEN_KEYS)  # stays in the workers
    if algo == "alphabpp":  # the weights reach the workers: after the updates, worker policies changed
        assert not torch.equal(batches[0].get("mcts_policy"), batches[1].get("mcts_policy"))

    first = config(algo, tmp_path / "resumed", collector="ray", workers=2, iterations=1)
    run(first)
    state = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")["algo"]["ray_workers"]
    positions = [w["source_position"] for w in state]
    assert 2 <= positions[0] < GENERATOR_STREAM_STRIDE + 2 <= positions[1]
    resumed, tail, frames_resumed = run(dataclasses.replace(first, iterations=2, resume=True))
    assert len(tail) == 1 and torch.equal(tail[0].get("action"), batches[1].get("action"))
    assert frames_resumed == frames and all(torch.equal(net[k], resumed[k]) for k in net)


@needs_ray
def test_prefetching_ray_workers_are_reproducible_and_resume_exactly(tmp_path, local_ray):
    """acktr with --prefetch on 2 workers: the first batch is the synchronous run's (same
    weights), the checkpoint holds the batch in flight, and a resumed run ends equal."""
    sync_cfg = config("acktr", tmp_path / "sync", collector="ray", workers=2, iterations=1)
    _, sync_batches, _ = run(sync_cfg)
    cfg = config("acktr", tmp_path / "straight", collector="ray", workers=2, iterations=3,
                 prefetch=True)
    net, batches, frames = run(cfg)
    assert len(batches) == 3 and frames == 3 * 20
    check_two_worker_batches(batches, rows=4)
    assert torch.equal(batches[0].get("action"), sync_batches[0].get("action"))

    first = dataclasses.replace(cfg, run_dir=str(tmp_path / "resumed"), iterations=1)
    run(first)
    state = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")["algo"]["ray_workers"]
    assert all(w["prefetched"]["batch_size"] == [2, 5] for w in state)
    resumed, tail, frames_resumed = run(dataclasses.replace(first, iterations=3, resume=True))
    assert [torch.equal(a.get("action"), b.get("action")) for a, b in zip(tail, batches[1:])] == [True, True]
    assert frames_resumed == frames and all(torch.equal(net[k], resumed[k]) for k in net)


@needs_ray
def test_ray_worker_zero_plays_the_single_process_stream(tmp_path, local_ray):
    """alphabpp: worker 0 of 2 collects what a local run of its rows collects."""
    _, ray_batches, _ = run(config("alphabpp", tmp_path / "ray", collector="ray", workers=2,
                                iterations=1, updates_per_iteration=0))
    _, local, _ = run(config("alphabpp", tmp_path / "local", num_envs=2, iterations=1,
                          updates_per_iteration=0))
    for key in ("sequence_id", "action", "mcts_policy", "episode_baseline"):
        assert torch.equal(ray_batches[0].get(key)[:2], local[0].get(key)), key


@needs_ray
def test_killed_worker_stops_the_run_and_keeps_the_checkpoint(tmp_path, local_ray):
    cfg = config("acktr", tmp_path, collector="ray", workers=2, iterations=3)
    algo = make_algorithm("acktr", cfg)
    ckpt = tmp_path / "checkpoint.pt"
    saved = {}
    iteration = algo.iteration

    def kill_then_iterate(index: int):
        if index == 1:  # after the first checkpoint: end worker 1's process
            saved["bytes"] = ckpt.read_bytes()
            os.kill(algo.collector.worker_pids()[1], signal.SIGKILL)
            time.sleep(1.0)
        return iteration(index)

    algo.iteration = kill_then_iterate
    try:
        with pytest.raises(WorkerLostError, match="--resume"):
            train(algo, cfg)
    finally:
        algo.close()
    assert ckpt.read_bytes() == saved["bytes"]
    assert load_checkpoint(ckpt)["iteration"] == 1


@needs_ray
def test_evaluate_with_two_workers_equals_one(tmp_path, local_ray):
    import importlib.util

    spec = importlib.util.spec_from_file_location("evaluate_recipe", ROOT / "recipes" / "evaluate.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    common = ["--policy", "best", "--data", "cut1", "--num", "5", "--buffer-size", "1",
              "--render", "0", "--no-progress"]
    one = recipe.main(common + ["--out", str(tmp_path / "one")])
    two = recipe.main(common + ["--out", str(tmp_path / "two"), "--workers", "2"])
    for a, b in zip(one["cells"], two["cells"]):
        assert a["per_sequence"] == b["per_sequence"] and a["mean"] == b["mean"]
    lines = [json.loads(line) for line in (tmp_path / "one" / "placements.jsonl").read_text().splitlines()]
    assert lines == [json.loads(line) for line in
                     (tmp_path / "two" / "placements.jsonl").read_text().splitlines()]
