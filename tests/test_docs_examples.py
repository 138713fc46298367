"""The python examples of the docs pages that are complete programs run as written.

(The README's own blocks run in ``test_readme.py``.) Pages whose snippets continue a
story (they use a ``policy`` or ``episode`` defined in prose) are not listed.
"""

from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = ["docs/symmetry.md", "docs/environment.md", "docs/bins.md"]


def python_blocks(page: str) -> list[str]:
    text = (ROOT / page).read_text()
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


@pytest.mark.parametrize("page", PAGES)
def test_docs_python_blocks_run_as_written(page):
    blocks = python_blocks(page)
    assert blocks, f"{page} has no python example"
    for code in blocks:
        exec(compile(code, page, "exec"), {"__name__": "docs"})


def test_replay_buffer_example_defines_what_it_uses():
    """The replay-buffer example (once in the README, now in docs/symmetry.md) is self-contained."""
    replay = [b for b in python_blocks("docs/symmetry.md") if "TensorDictPrioritizedReplayBuffer" in b]
    assert len(replay) == 1
    assert "td = " in replay[0] and "new_errors = " in replay[0]
