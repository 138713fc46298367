"""The README's code blocks run as written (its examples are already small).

Every ```python block is executed and every ```bash block is run, in a scratch folder
where ``recipes`` points at the repository's, with ``python`` being this interpreter.
The two setup commands (``bash scripts/...``) are left out: they build the venv and
would run this very suite.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETUP = re.compile(r"^bash scripts/", re.MULTILINE)


def readme_blocks() -> list[tuple[str, str]]:
    """``(language, code)`` of every fenced block of README.md, in order."""
    text = (ROOT / "README.md").read_text()
    return re.findall(r"^```(\w+)\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    """A folder with ``recipes`` linked in and ``python`` on PATH meaning this interpreter."""
    (tmp_path / "recipes").symlink_to(ROOT / "recipes")
    bin_dir = tmp_path / ".bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "python"  # a wrapper, not a link: a link would lose the venv
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "OMP_NUM_THREADS": "1"}
    return tmp_path, env


def test_readme_has_python_and_bash_examples():
    langs = [lang for lang, _ in readme_blocks()]
    assert "python" in langs and langs.count("bash") >= 3
    assert SETUP.search(readme_blocks()[0][1]), "the README starts with the two setup commands"


def test_readme_code_blocks_run_as_written(scratch):
    folder, env = scratch
    ran = 0
    for lang, code in readme_blocks():
        if lang == "python":
            exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
        elif lang == "bash" and not SETUP.search(code):
            done = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=folder, env=env,
                                  capture_output=True, text=True, timeout=600)
            assert done.returncode == 0, f"README block failed:\n{code}\n{done.stderr[-3000:]}"
        else:
            continue
        ran += 1
    assert ran >= 4
    assert (folder / "outputs" / "quickstart" / "placements.jsonl").exists()
    assert (folder / "runs" / "ppo_demo" / "network.pt").exists()
    assert (folder / "outputs" / "ppo_demo.png").exists()
