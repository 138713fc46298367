"""Packaging: every package folder is listed in pyproject.toml (the list is explicit); docs are
filled in; rlpack's imports form no circle."""

import ast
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


def _modules() -> dict[str, pathlib.Path]:
    """Every module of the listed packages (``rlpack.envs.core``, ...) and its file."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = config["package-dir"]
    modules = {}
    for package in config["packages"]:
        top = max((name for name in dirs if package == name or package.startswith(name + ".")), key=len)
        folder = ROOT / dirs[top] / pathlib.Path(*package[len(top):].split(".")[1:])
        for file in folder.glob("*.py"):
            modules[package if file.stem == "__init__" else f"{package}.{file.stem}"] = file
    return modules


def _imports(name: str, file: pathlib.Path, modules: dict[str, pathlib.Path]) -> set[str]:
    """The rlpack modules ``name`` imports, at any depth of its code (lazy imports count).

    Importing ``a.b.c`` runs ``a`` and ``a.b`` first, so those count too, except the
    importer's own packages (already running when it runs).
    """
    package = name if file.stem == "__init__" else name.rpartition(".")[0]
    own = {name.rsplit(".", i)[0] for i in range(name.count(".") + 1)}
    found = set()
    for node in ast.walk(ast.parse(file.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
            source = node.module if not node.level else ".".join(filter(None, (base, node.module)))
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target:
                if target in modules and target not in own:
                    found.add(target)
                target = target.rpartition(".")[0]
    return found


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (a list that starts and ends at one module), or None."""
    state: dict[str, str] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_sees_a_circle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_rlpack_imports_form_no_circle():
    """Walks every import statement of every rlpack module (the lazy ones in functions too)."""
    modules = _modules()
    assert {"rlpack.policies", "rlpack.planners.rollout", "rlpack.envs.core"} <= set(modules)
    graph = {name: _imports(name, file, modules) for name, file in modules.items()}
    assert "rlpack.heuristics" in graph["rlpack.planners.rollout"]
    cycle = _find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)
