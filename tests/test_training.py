"""The shared training loop: config flags, atomic checkpoints, resume after SIGKILL."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass

import pytest
import torch

from rlpack.training import CommonConfig, load_checkpoint, parse_config, read_metric, save_checkpoint
from rlpack.training.bundle import (MAX_FILE_BYTES, pack_bundle, pack_start, read_bundle_checkpoint,
                                   unpack_bundle)
from rlpack.training.loop import Algorithm, check_resume_config, train


@dataclass
class _Cfg(CommonConfig):
    sleep: float = 0.0


class _Counter(Algorithm):
    """A stand-in algorithm: one parameter, one SGD step per iteration."""

    name = "counter"
    fail_at = -1  # raise in this iteration (a crash after a checkpoint)

    def __init__(self, cfg: _Cfg):
        self.cfg = cfg
        self.w = torch.nn.Parameter(torch.tensor(5.0))
        self.opt = torch.optim.SGD([self.w], lr=0.1)
        self.steps = 0

    def iteration(self, index):
        time.sleep(self.cfg.sleep)
        if index == self.fail_at:
            raise RuntimeError("crash")
        self.opt.zero_grad()
        loss = (self.w - torch.randn(()) * 0.01) ** 2
        loss.backward()
        self.opt.step()
        self.steps += 1
        return {"loss": loss.item()}

    def state_dict(self):
        return {"w": self.w.detach().clone(), "opt": self.opt.state_dict(), "steps": self.steps}

    def load_state_dict(self, state):
        with torch.no_grad():
            self.w.copy_(state["w"])
        self.opt.load_state_dict(state["opt"])
        self.steps = state["steps"]

    def evaluate(self):
        return {"w": float(self.w)}

    def export_network(self, path, **extra):
        save_checkpoint(path, {"w": self.w.detach(), **extra})

    @property
    def frames(self):
        return self.steps


def test_config_flags_and_yaml(tmp_path):
    yaml_file = tmp_path / "c.yaml"
    yaml_file.write_text("buffer_size: 3\nlr: 0.5\n")
    cfg = parse_config(_Cfg, ["--config", str(yaml_file), "--lr", "0.25", "--no-progress",
                              "--bin-size", "6", "8", "5"])
    assert (cfg.buffer_size, cfg.lr, cfg.progress, cfg.bin_size) == (3, 0.25, False, (6, 8, 5))
    yaml_file.write_text("not_a_field: 1\n")
    with pytest.raises(ValueError, match="not_a_field"):
        parse_config(_Cfg, ["--config", str(yaml_file)])


def test_a_runs_config_json_is_a_config_file(tmp_path):
    """A run folder's config.json (JSON writes 2e-05, which YAML 1.1 reads as a string)."""
    cfg = _Cfg(lr=2e-05, bin_size=(6, 8, 5))
    (tmp_path / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
    again = parse_config(_Cfg, ["--config", str(tmp_path / "config.json"), "--resume"])
    assert (again.lr, again.bin_size, again.resume) == (2e-05, (6, 8, 5), True)


def test_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint(bad)
    save_checkpoint(tmp_path / "ok.pt", {"a": 1})
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"] == []


def test_resume_continues_and_refuses_overwrite(tmp_path):
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=4, checkpoint_every=2, eval_every=2,
               wandb="disabled", progress=False)
    train(_Counter(cfg), cfg)
    with pytest.raises(FileExistsError, match="--resume"):
        train(_Counter(cfg), cfg)
    cfg.resume, cfg.iterations = True, 6
    algo = _Counter(cfg)
    out = train(algo, cfg)
    assert out["iteration"] == 6 and algo.steps == 6
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["iteration"] == 6


def test_network_files_record_the_run_time_and_iterations_across_a_resume(tmp_path):
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=2, checkpoint_every=2, eval_every=0,
               wandb="disabled", progress=False, sleep=0.2)
    train(_Counter(cfg), cfg)
    first = load_checkpoint(tmp_path / "run" / "network.pt")  # seconds rounded to 0.1
    assert first["iterations"] == 2 and first["train_seconds"] >= 0.3
    cfg.resume, cfg.iterations = True, 4
    train(_Counter(cfg), cfg)
    second = load_checkpoint(tmp_path / "run" / "network.pt")
    assert second["iterations"] == 4  # the resumed run's time adds to the first part's
    assert second["train_seconds"] >= first["train_seconds"] + 0.3


class _Worsening(_Counter):
    """Its held-out score only falls: the run must select the network it started from."""

    name = "worsening"

    def evaluate(self):
        return {"utilization": 0.5 - 0.01 * self.steps}

    def export_network(self, path, **extra):
        save_checkpoint(path, {"w": self.w.detach(), "steps": self.steps, **extra})


def test_a_new_run_scores_its_starting_network_and_keeps_it_when_nothing_beats_it(tmp_path):
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=4, checkpoint_every=2, eval_every=2,
               wandb="disabled", progress=False)
    train(_Worsening(cfg), cfg)
    assert load_checkpoint(tmp_path / "run" / "network_best.pt")["steps"] == 0
    steps, values = read_metric(tmp_path / "run", "eval/utilization")
    assert steps == [0, 2, 4] and values == pytest.approx([0.5, 0.48, 0.46])


SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_training import _Cfg, _Counter
    from rlpack.training.loop import train
    cfg = _Cfg(run_dir={run!r}, iterations=40, checkpoint_every=2, eval_every=0,
               wandb="disabled", progress=False, sleep=0.05, resume=True)
    algo = _Counter(cfg)
    train(algo, cfg)
    print("STEPS", algo.steps)
""")


def test_sigkill_then_resume_reaches_same_step_count(tmp_path):
    run = tmp_path / "run"
    script = tmp_path / "run_counter.py"
    script.write_text(SCRIPT.format(tests=str(pathlib.Path(__file__).parent), run=str(run)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    ckpt = run / "checkpoint.pt"
    deadline = time.time() + 600  # a wait, not a timing: on a loaded machine start-up is slow
    while time.time() < deadline:  # kill once a few checkpoints are down
        if ckpt.exists() and load_checkpoint(ckpt)["iteration"] >= 6:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(ckpt)["iteration"]
    assert 6 <= saved < 40
    finished = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr
    assert "STEPS 40" in finished.stdout
    assert load_checkpoint(ckpt)["iteration"] == 40
    loss_rows = (run / "csv" / "counter" / "scalars" / "loss.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in loss_rows] == list(range(1, 41))  # each step once
    assert json.loads((run / "config.json").read_text())["iterations"] == 40


def test_atomic_files_get_the_usual_mode(tmp_path):
    from rlpack.atomic import write_json

    write_json(tmp_path / "r.json", {"a": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "r.json").stat().st_mode & 0o777 == 0o666 & ~mask


def test_npz_files_keep_tensors_exact_and_reject_what_they_cannot(tmp_path):
    import torch

    from rlpack.atomic import read_npz, write_npz

    tensors = {"visits": torch.rand(3, 5), "mask": torch.rand(3, 5) > 0.5, "action": torch.tensor([4, 0, 2])}
    write_npz(tmp_path / "c.npz", tensors)
    back = read_npz(tmp_path / "c.npz")
    assert set(back) == set(tensors)
    assert all(back[k].dtype == v.dtype and torch.equal(back[k], v) for k, v in tensors.items())
    with pytest.raises(TypeError, match="bfloat16"):
        write_npz(tmp_path / "d.npz", {"x": torch.zeros(2, dtype=torch.bfloat16)})
    with pytest.raises(TypeError, match="str names"):
        write_npz(tmp_path / "d.npz", {1: torch.zeros(2)})
    assert not (tmp_path / "d.npz").exists()  # nothing half-written


def test_merges_under_the_lock_lose_no_rows(tmp_path):
    """Processes merging rows into one results file side by side (each read-merge-write
    under ``locked``) keep every row."""
    path = tmp_path / "rows.json"
    merge = ("import json, os, sys, time; from rlpack.atomic import locked, write_json\n"
             "for i in range(5):\n"
             "    with locked(sys.argv[1]):\n"
             "        rows = json.load(open(sys.argv[1]))['rows'] if os.path.exists(sys.argv[1]) else []\n"
             "        time.sleep(0.01)  # widen the window a lost update needs\n"
             "        write_json(sys.argv[1], {'rows': rows + [sys.argv[2] + str(i)]})\n")
    procs = [subprocess.Popen([sys.executable, "-c", merge, str(path), name]) for name in "abc"]
    assert all(p.wait(timeout=120) == 0 for p in procs)
    assert sorted(json.loads(path.read_text())["rows"]) == sorted(f"{n}{i}" for n in "abc" for i in range(5))


def _cfg(tmp_path, **kwargs) -> _Cfg:
    base = dict(run_dir=str(tmp_path / "run"), iterations=4, checkpoint_every=2, eval_every=0,
                wandb="disabled", progress=False)
    return _Cfg(**{**base, **kwargs})


class _Planted:
    """Unpickling this runs code: it writes a marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.write_text, (pathlib.Path(self.marker), "code ran"))


def test_resume_never_runs_a_planted_pickle(tmp_path):
    cfg = _cfg(tmp_path)
    train(_Counter(cfg), cfg)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    marker = tmp_path / "pwned"
    state = torch.load(ckpt, weights_only=False)
    state["algo"]["payload"] = _Planted(marker)
    torch.save(state, ckpt)  # a file someone planted in the run folder
    cfg.resume, cfg.iterations = True, 6
    with pytest.raises(ValueError, match="weights_only=True"):
        train(_Counter(cfg), cfg)
    assert not marker.exists()
    with pytest.raises(ValueError, match="weights_only"):
        load_checkpoint(ckpt)
    assert not marker.exists()


def test_checkpoints_hold_only_safe_types(tmp_path):
    cfg = _cfg(tmp_path)
    train(_Counter(cfg), cfg)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(tmp_path / "run" / "checkpoint.pt") == []


def test_stale_temp_files_are_removed_at_start(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    stale = run / ".checkpoint.pt.k3j_9x2a.tmp"  # what a kill during a checkpoint write leaves
    stale.write_bytes(b"\0" * 1000)
    keep = run / "notes.tmp"  # not one of rlpack's temporary files
    keep.write_text("mine")
    cfg = _cfg(tmp_path, iterations=1)
    train(_Counter(cfg), cfg)
    assert not stale.exists() and keep.exists()
    assert ".checkpoint.pt.k3j_9x2a.tmp" in capsys.readouterr().err


def test_resume_without_a_checkpoint_starts_fresh_and_says_so(tmp_path, capsys):
    cfg = _cfg(tmp_path, resume=True)
    algo = _Counter(cfg)
    assert train(algo, cfg)["iteration"] == 4 and algo.steps == 4
    assert "no checkpoint" in capsys.readouterr().err


def test_resume_after_a_crash_writes_no_csv_row_twice(tmp_path):
    cfg = _cfg(tmp_path, iterations=6, checkpoint_every=3)
    crashing = _Counter(cfg)
    crashing.fail_at = 4  # iterations 0..3 logged (steps 1..4), checkpoint after step 3
    with pytest.raises(RuntimeError, match="crash"):
        train(crashing, cfg)
    cfg2 = _cfg(tmp_path, iterations=6, checkpoint_every=3, resume=True)
    rows = (tmp_path / "run" / "csv" / "counter" / "scalars" / "loss.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4]
    train(_Counter(cfg2), cfg2)
    rows = (tmp_path / "run" / "csv" / "counter" / "scalars" / "loss.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4, 5, 6]


def test_resume_with_another_config_names_the_fields(tmp_path):
    cfg = _cfg(tmp_path)
    train(_Counter(cfg), cfg)
    other = _cfg(tmp_path, resume=True, iterations=8, buffer_size=3, net_width=32, bin_size=(8, 8, 8))
    with pytest.raises(ValueError, match=r"bin_size: \(10, 10, 10\) -> \(8, 8, 8\); buffer_size: 1 -> 3; "
                                         r"net_width: 64 -> 32"):
        train(_Counter(other), other)
    ok = _cfg(tmp_path, resume=True, iterations=6, checkpoint_every=3, progress=False)  # run control only
    assert train(_Counter(ok), ok)["iteration"] == 6


def test_resume_of_another_algorithm_or_unfit_state_is_a_named_error(tmp_path):
    cfg = _cfg(tmp_path)
    train(_Counter(cfg), cfg)

    class _Other(_Counter):
        name = "other"

    cfg.resume = True
    with pytest.raises(ValueError, match="is a 'counter' run; this is 'other'"):
        train(_Other(cfg), cfg)

    class _Wider(_Counter):  # a state dict that does not fit, e.g. after a code change
        def load_state_dict(self, state):
            with torch.no_grad():
                self.w.copy_(torch.zeros(3))

    with pytest.raises(ValueError, match="does not fit this counter run: RuntimeError"):
        train(_Wider(cfg), cfg)


def test_run_dir_that_is_a_file_is_refused(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    cfg = _cfg(tmp_path, run_dir=str(path))
    with pytest.raises(FileExistsError, match="is a file"):
        train(_Counter(cfg), cfg)


def _train_recipe():
    import runpy

    return runpy.run_path(str(pathlib.Path(__file__).parents[1] / "recipes" / "train.py"), run_name="recipe")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_train_recipe_device_cuda_without_a_gpu_fails_before_any_work(tmp_path):
    main = _train_recipe()["main"]
    run = tmp_path / "run"
    with pytest.raises(ValueError, match="no CUDA GPU"):
        main(["--algo", "ppo", "--device", "cuda", "--run-dir", str(run), "--wandb", "disabled"])
    assert not run.exists()


def test_train_recipe_run_dir_that_is_a_file_fails_before_any_work(tmp_path):
    main = _train_recipe()["main"]
    (tmp_path / "run").write_text("x")
    with pytest.raises(FileExistsError, match="--run-dir .*is an existing file"):
        main(["--algo", "ppo", "--run-dir", str(tmp_path / "run"), "--wandb", "disabled"])


@pytest.mark.parametrize("limit", [MAX_FILE_BYTES, 4096])
def test_a_resume_bundle_goes_on_as_the_run_would_have(tmp_path, limit):
    """Pack a run, unpack it elsewhere, resume both: the same iterations, weights and logs
    (at 4 KiB a file the ~11 KiB packed checkpoint is cut into three parts)."""
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=4, checkpoint_every=2, eval_every=2,
               wandb="disabled", progress=False)
    train(_Counter(cfg), cfg)
    bundle = pack_bundle(tmp_path / "run", tmp_path / "bundle", max_file_bytes=limit)
    parts = sorted(p.name for p in bundle.glob("checkpoint.pt.gz*"))
    assert parts == (["checkpoint.pt.gz"] if limit == MAX_FILE_BYTES else
                     ["checkpoint.pt.gz.000", "checkpoint.pt.gz.001", "checkpoint.pt.gz.002"])
    assert all(p.stat().st_size <= limit for p in bundle.rglob("*") if p.is_file())
    assert not (bundle / "checkpoint.pt").exists()
    assert read_bundle_checkpoint(bundle)["iteration"] == 4
    unpack_bundle(bundle, tmp_path / "again")
    with pytest.raises(FileExistsError, match="overwrite a run"):
        unpack_bundle(bundle, tmp_path / "again")
    finals = []
    for name in ("run", "again"):
        cfg.run_dir, cfg.resume, cfg.iterations = str(tmp_path / name), True, 6
        torch.manual_seed(0)
        algo = _Counter(cfg)
        train(algo, cfg)
        finals.append((float(algo.w), algo.steps, (tmp_path / name / "csv").exists()))
    assert finals[0] == finals[1] and finals[0][1] == 6


def test_every_bundle_file_over_the_limit_goes_in_parts_and_unpacks_whole(tmp_path):
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=2, checkpoint_every=2, eval_every=0,
               wandb="disabled", progress=False)
    train(_Counter(cfg), cfg)
    bundle = pack_bundle(tmp_path / "run", tmp_path / "bundle", max_file_bytes=256)
    assert all(p.stat().st_size <= 256 for p in bundle.rglob("*") if p.is_file())
    assert (bundle / "config.json.000").is_file() and not (bundle / "config.json").exists()
    again = unpack_bundle(bundle, tmp_path / "again")
    for name in ["checkpoint.pt", "config.json", *(p.relative_to(tmp_path / "run").as_posix()
                                                   for p in (tmp_path / "run" / "csv").rglob("*.csv"))]:
        assert (again / name).read_bytes() == (tmp_path / "run" / name).read_bytes(), name
    with pytest.raises(FileNotFoundError, match="no resume bundle"):
        unpack_bundle(tmp_path / "nothing", tmp_path / "third")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        pack_bundle(tmp_path / "nothing", tmp_path / "bundle2")
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable rlpack checkpoint"):
        pack_bundle(tmp_path / "run", tmp_path / "bundle3")
    assert not (tmp_path / "bundle3").exists()


def test_a_bundle_missing_a_checkpoint_part_is_refused_naming_it(tmp_path):
    cfg = _Cfg(run_dir=str(tmp_path / "run"), iterations=2, checkpoint_every=2, eval_every=0,
               wandb="disabled", progress=False)
    train(_Counter(cfg), cfg)
    bundle = pack_bundle(tmp_path / "run", tmp_path / "bundle", max_file_bytes=4096)
    (bundle / "checkpoint.pt.gz.001").unlink()
    with pytest.raises(ValueError, match=r"missing checkpoint.pt.gz.001"):
        unpack_bundle(bundle, tmp_path / "again")
    assert not (tmp_path / "again").exists()
    (bundle / "checkpoint.pt.gz.002").rename(bundle / "checkpoint.pt.gz.001")  # a short join
    with pytest.raises(ValueError, match="not a readable rlpack checkpoint"):
        read_bundle_checkpoint(bundle)


def test_a_start_holds_the_network_in_bfloat16_and_loads_as_float32(tmp_path):
    from rlpack.models import EnvShape, PackingNet, load_network, save_checkpoint

    net = PackingNet(EnvShape((4, 4, 4)), "tiny")
    save_checkpoint(tmp_path / "network.pt", net, frames=7)
    start = pack_start(tmp_path / "network.pt", tmp_path / "starts" / "run.pt")
    loaded = load_network(start)
    for name, value in net.state_dict().items():
        again = loaded.state_dict()[name]
        assert again.dtype == value.dtype
        expect = value.to(torch.bfloat16).to(value.dtype) if value.is_floating_point() else value
        assert torch.equal(again, expect), name
    assert start.stat().st_size < (tmp_path / "network.pt").stat().st_size
    with pytest.raises(ValueError, match="over .*nothing written"):
        pack_start(tmp_path / "network.pt", tmp_path / "small.pt", max_file_bytes=100)
    assert not (tmp_path / "small.pt").exists()


def test_committed_starts_load_and_are_under_the_limit():
    from rlpack.models import load_network

    root = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results" / "networks" / "starts"
    for start in sorted(root.glob("*.pt")):
        assert start.stat().st_size <= MAX_FILE_BYTES
        assert load_network(start).shape.bin_size == (10, 10, 10)


def test_committed_resume_bundles_resume_with_their_own_config():
    """Each bundle under docs/results/networks/resume/ (a run a later session goes on with
    ``--resume``) holds a checkpoint its own config.json may resume, its CSV logs, and no
    file over the repository's limit."""
    root = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results" / "networks" / "resume"
    for bundle in sorted(p for p in root.glob("*") if p.is_dir()):
        state = read_bundle_checkpoint(bundle)
        config = json.loads((bundle / "config.json").read_text())
        check_resume_config(state, state["algorithm"], config, bundle / "checkpoint.pt.gz")
        assert set(state["csv_sizes"]) <= {p.relative_to(bundle).as_posix() for p in bundle.rglob("*.csv")}
        assert all(p.stat().st_size <= MAX_FILE_BYTES for p in bundle.rglob("*") if p.is_file())


def test_bundle_docstring_example():
    import doctest

    from rlpack.training import bundle

    assert doctest.testmod(bundle).failed == 0
