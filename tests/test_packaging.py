"""Packaging: every package folder is listed in pyproject.toml (the list is explicit); docs are filled in."""

import pathlib
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_every_package_is_listed():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    dirs = config["package-dir"]
    found = set()
    for name, folder in dirs.items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base).parts
            if "__pycache__" in rel:
                continue
            found.add(".".join((name, *rel)))
    # sub-folders of rlpack that are mapped elsewhere (envs, transforms) are not on disk under rlpack/
    assert found - listed == set(), f"add these to [tool.setuptools] packages: {sorted(found - listed)}"
    assert listed - found == set(), f"listed but missing on disk: {sorted(listed - found)}"


def test_docs_have_no_unfilled_placeholders():
    """README and the docs are hand-edited: no ``@@NAME@@`` marker may be left in them."""
    import re

    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        left = re.findall(r"@@[A-Z_]+@@", path.read_text())
        assert not left, f"{path.relative_to(ROOT)}: fill in {left}"
