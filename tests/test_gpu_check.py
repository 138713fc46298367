"""scripts/gpu_check.sh and its report (rlpack.bench.gpu): they parse, the benchmarks take
``--device``, and the report puts both sides of each figure in one row."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest
import torch

from rlpack.bench import env as bench_env
from rlpack.bench import gpu
from rlpack.bench import mcts as bench_mcts
from rlpack.bench import train as bench_train

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts/gpu_check.sh"
BENCHES = [bench_env, bench_mcts, bench_train]


def test_script_parses_and_names_its_steps():
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)
    text = SCRIPT.read_text()
    for step in ("tests/test_device.py", "recipes/configs/alphabpp_paper.yaml", "--resume",
                 "recipes/evaluate.py", "rlpack.bench.env", "rlpack.bench.mcts",
                 "rlpack.bench.train", "rlpack.bench.gpu", "docs/bench/gpu.json"):
        assert step in text, step
    bad = subprocess.run(["bash", str(SCRIPT), "--bogus"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown argument --bogus" in bad.stderr


@pytest.mark.parametrize("bench", BENCHES, ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_each_benchmark_takes_a_device(bench, capsys):
    with pytest.raises(SystemExit) as done:
        bench.main(["--help"])
    assert done.value.code == 0 and "--device" in capsys.readouterr().out
    if not torch.cuda.is_available():  # a named error before any work
        with pytest.raises(SystemExit) as done:
            bench.main(["--device", "cuda", "--out", "unused.json"])
        assert done.value.code == 2 and "no CUDA GPU is available" in capsys.readouterr().err


@pytest.mark.parametrize("bench", BENCHES, ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_a_device_run_never_overwrites_the_committed_cpu_figures(bench, capsys, monkeypatch):
    monkeypatch.setattr("rlpack.bench.device.check_device", lambda device: device)  # any device
    with pytest.raises(SystemExit) as done:
        bench.main(["--device", "cuda"])
    assert done.value.code == 2 and "needs --out" in capsys.readouterr().err


def test_env_benchmark_dry_run_writes_where_told(tmp_path):
    out = tmp_path / "env.device.json"
    subprocess.run([sys.executable, "-m", "rlpack.bench.env", "--seconds", "0.01", "--device", "cpu",
                    "--out", str(out)], check=True, capture_output=True, cwd=ROOT)
    rows = json.loads(out.read_text())["results"]
    assert {(r["N"], r["b"], r["k"]) for r in rows} == {(n, b, k) for b, k in bench_env.CONFIGS
                                                         for n in bench_env.BATCHES}


def test_report_puts_both_sides_in_one_row(tmp_path, capsys):
    rows = lambda rate: [{"part": "network", "oracle": True, "N": 16, "b": 1, "k": 0,  # noqa: E731
                          "simulations_per_s": rate}]
    (tmp_path / "mcts.device.json").write_text(json.dumps({"results": rows(400.0)}))
    (tmp_path / "mcts.cpu.json").write_text(json.dumps({"results": rows(100.0)}))
    steps = tmp_path / "steps.tsv"
    steps.write_text("tests\tok\t12.5\tpytest\nbench_env_device\ttimeout\t30\tpython -m ...\n")
    out = tmp_path / "gpu.json"
    gpu.main(["--dir", str(tmp_path), "--steps", str(steps), "--device", "cpu", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data["device"] == "cpu" and "torch" in data and "cuda" in data
    assert [s["status"] for s in data["steps"]] == ["ok", "timeout"]
    (row,) = data["figures"]
    assert (row["device"], row["cpu"], row["ratio"]) == (400.0, 100.0, 4.0)
    table = capsys.readouterr().out
    assert "timeout" in table and "4.00x" in table
