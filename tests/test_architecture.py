"""The package's layout is its architecture: role subpackages on ordered layers, every import
running down (or within) a layer, no import cycle (a static walk of every module's imports), no
module over 400 lines, a small package root."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ut3_gym"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module, name: str, is_package: bool, modules: set[str], deep: bool):
    """Modules of the package that ``name`` imports: at module level (``deep``: anywhere),
    leaving out ``if TYPE_CHECKING:`` blocks (they never run)."""
    out: set[str] = set()

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, ast.If) and _is_type_checking(node):
                visit(node.orelse)
                continue
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name in modules)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                for a in node.names:
                    target = f"{base}.{a.name}"
                    if target in modules:
                        out.add(target)
                    elif base in modules:
                        out.add(base)
            for field in ("body", "orelse", "finalbody", "handlers"):
                inner = getattr(node, field, None)
                if isinstance(inner, list) and (deep or not isinstance(node, _SCOPES)):
                    visit([n for n in inner if isinstance(n, ast.stmt | ast.ExceptHandler)])

    visit(tree.body)
    out.discard(name)
    return out


_SCOPES = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)


def import_graph(deep: bool = False) -> dict[str, set[str]]:
    """Module name → package modules it imports."""
    files = sorted(PACKAGE.rglob("*.py"))
    modules = {_module_name(p) for p in files}
    return {
        _module_name(p): _imports(
            ast.parse(p.read_text()), _module_name(p), p.name == "__init__.py", modules, deep
        )
        for p in files
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, …, a], or ``None``."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state:
                found = dfs(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = dfs(node)
            if found:
                return found
    return None


@pytest.mark.parametrize("deep", [False, True], ids=["module-level", "function-level-too"])
def test_imports_have_no_cycle(deep: bool) -> None:
    """No cycle among module-level imports, nor once the imports deferred into functions are
    counted (a deferred import only hides a circle: env ↔ tables, checkpoint ↔ pretrain and
    tasks ↔ world.recorded were such)."""
    graph = import_graph(deep)
    assert "ut3_gym.world.stream" in graph["ut3_gym.envs.lam"]  # the walk sees imports
    assert deep == ("ut3_gym.world.recorded" in graph["ut3_gym.tasks.files"])  # deferred ones
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " → ".join(cycle or [])


def test_the_walk_finds_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_version_has_one_source() -> None:
    import tomllib

    import ut3_gym
    from ut3_gym import _version
    from ut3_gym.replay import tables

    project = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["hatch"]["version"]["path"] == "ut3_gym/_version.py"
    assert ut3_gym.__version__ == _version.__version__
    assert "+cells" in tables.CODE_VERSION  # the cells' version, not the package's


LAYERS: tuple[tuple[str, ...], ...] = (
    ("_version", "_internal"),
    (
        "metrics",
        "world.scene",
        "world.render",
        "world.shifts",
        "world.weather",
        "world.recorded",
        "ttt.objectives",
    ),
    ("tasks",),
    ("world",),  # streams of tasks: world.stream, world.sheet, the package
    ("model",),
    ("viz",),
    ("ttt",),  # engine, cost profile, clock, curves
    ("replay",),
    ("envs",),
    ("agents",),
    ("provenance",),
    ("leaderboard",),
    ("cli",),
    ("",),  # the package root: ``import ut3_gym`` registers the envs
)
"""Rooms from the bottom up; a module's room is its longest matching prefix. A module imports
from its own layer or the ones below only."""


def _layer(module: str) -> int:
    best, layer = -1, -1
    for i, rooms in enumerate(LAYERS):
        for room in rooms:
            inside = module == room or module.startswith(room + ".") or room == ""
            if inside and len(room) > best:
                best, layer = len(room), i
    return layer


def _short(module: str) -> str:
    return module.removeprefix("ut3_gym").lstrip(".")


def test_every_import_runs_down_a_layer() -> None:
    """Imports deferred into functions count: a deferred import only hides a dependency."""
    up = []
    for module, targets in import_graph(deep=True).items():
        for target in targets:
            if _layer(_short(target)) > _layer(_short(module)):
                up.append(f"{module} (layer {_layer(_short(module))}) imports {target}")
    assert not up, "\n".join(sorted(up))


def test_every_module_sits_in_a_layer_and_the_root_is_small() -> None:
    assert _layer("envs.lam") > _layer("replay.tables") > _layer("world.stream")
    assert _layer("world.stream") > _layer("tasks.spec") > _layer("world.shifts")
    root = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(root) <= 6, root


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: p.name)
def test_no_module_over_400_lines(path: Path) -> None:
    n = len(path.read_text().splitlines())
    assert n <= 400, f"{path.relative_to(PACKAGE.parent)} has {n} lines"


def _subpackage(module: str) -> str:
    """``ut3_gym.agents.sb3.load`` → ``ut3_gym.agents``: the role package a module sits in."""
    return ".".join(module.split(".")[:2])


def test_private_names_stay_inside_their_package() -> None:
    """A private name (``_x``) is imported only within its own role package: packages use
    each other's public API."""
    crossing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        here = _module_name(path)
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ut3_gym")):
                continue
            for alias in node.names:
                private = alias.name.startswith("_") and not alias.name.startswith("__")
                if private and _subpackage(node.module or "") != _subpackage(here):
                    crossing.append(f"{here} imports {node.module}.{alias.name}")
    assert not crossing, crossing
