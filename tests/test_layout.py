"""The layout shows the design (issue 16): no import cycles, and the world and the agents
never import each other's code (what both use lives in ``mission/`` or ``protocol/``).

The graph is read from the sources (``ast``), not from a running interpreter, so every
import counts: at module level, inside a function (a lazy import is still a dependency),
and under ``if TYPE_CHECKING:`` (a reader follows it too). An edge ``a -> b`` means
module ``a`` names module ``b`` (or a name defined in it) in an import statement;
importing a package's ``__init__`` by importing one of its modules is not an edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "mission", "agents", "world", "auvfleet")
#: the design card's folders, installed under the one import name (pyproject's package-dir)
MAPPED = ("protocol", "mission", "agents", "world")
#: folders installed under the one import name for their data only (no code to check)
DATA = {"examples": "auvfleet.examples"}


def side(module: str) -> str:
    """The folder a dotted module name lives in: ``auvfleet.world.core`` -> ``world``."""
    parts = module.split(".")
    return parts[1] if parts[0] == "auvfleet" and len(parts) > 1 and parts[1] in MAPPED else parts[0]


def modules(root: Path = ROOT) -> dict[str, tuple[Path, bool]]:
    """Every module of the project's packages: dotted name -> (file, is a package)."""
    found: dict[str, tuple[Path, bool]] = {}
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if pkg in MAPPED:
                parts.insert(0, "auvfleet")
            is_pkg = parts[-1] == "__init__"
            found[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return found


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """module -> {module it imports: line of the first such import}, project modules only."""
    mods = modules(root)

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for m, (path, is_pkg) in mods.items():
        package = m if is_pkg else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                names = [module] + [f"{module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                target = resolve(name)
                # `from pkg import mod` names pkg too: only the most precise target counts
                if target and target != m and not any(
                    t != target and t.startswith(target + ".") for t in map(resolve, names) if t
                ):
                    graph[m].setdefault(target, node.lineno)
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _describe(graph: dict[str, dict[str, int]], comp: list[str]) -> str:
    return "; ".join(f"{a} -> {b} (line {graph[a][b]})" for a in comp for b in sorted(graph[a]) if b in comp)


def test_no_import_cycles() -> None:
    graph = import_graph()
    found = cycles(graph)
    assert not found, "import cycles: " + " | ".join(_describe(graph, c) for c in found)


def _crossings(graph: dict[str, dict[str, int]], src: str, dst: str) -> list[str]:
    return [
        f"{a} -> {b} (line {line})" for a, targets in sorted(graph.items()) for b, line in sorted(targets.items())
        if side(a) == src and side(b) == dst
    ]


def test_world_never_imports_agents() -> None:
    assert _crossings(import_graph(), "world", "agents") == []


def test_agents_never_import_world() -> None:
    assert _crossings(import_graph(), "agents", "world") == []


def test_mission_and_protocol_import_neither_side() -> None:
    graph = import_graph()
    for low in ("mission", "protocol"):
        for side in ("agents", "world", "auvfleet"):
            assert _crossings(graph, low, side) == [], f"{low}/ imports {side}/"


def test_the_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    """The checker itself: a cycle made of a lazy import, a relative one and a type-only one is found."""
    pkg = tmp_path / "world"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from auvfleet.world import c\n")
    (pkg / "c.py").write_text("import auvfleet.world.a\n")
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "__init__.py").write_text("")
    (tmp_path / "agents" / "x.py").write_text("from auvfleet.world.a import f\n")
    graph = import_graph(tmp_path)
    w = "auvfleet.world"
    assert graph[f"{w}.a"] == {f"{w}.b": 2} and graph[f"{w}.b"] == {f"{w}.c": 3}
    assert graph[f"{w}.c"] == {f"{w}.a": 1}
    assert cycles(graph) == [[f"{w}.a", f"{w}.b", f"{w}.c"]]
    assert _crossings(graph, "agents", "world") == [f"auvfleet.agents.x -> {w}.a (line 1)"]


def test_every_package_is_packaged_and_in_the_image() -> None:
    """A new top-level package is installed (pyproject) and copied into the image (docker/Dockerfile)."""
    import tomllib

    setup = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    packaged = set(setup["packages"])
    copied = {line.split()[1].rstrip("/") for line in (ROOT / "docker" / "Dockerfile").read_text(encoding="utf-8").splitlines()
              if line.startswith("COPY ")}
    on_disk = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file() and p.name not in ("tests", "bench")}
    assert on_disk == set(PACKAGES) | set(DATA)
    for folder, name in DATA.items():
        assert setup["package-dir"].get(name) == folder and name in packaged, f"pyproject.toml does not install {folder}/"
        assert folder in copied, f"docker/Dockerfile does not copy {folder}/"
    for pkg in PACKAGES:
        assert pkg in copied, f"docker/Dockerfile does not copy {pkg}/"
        assert setup["package-dir"].get(pkg if pkg == "auvfleet" else f"auvfleet.{pkg}") == pkg, \
            f"pyproject.toml does not install {pkg}/ under auvfleet"
        for init in (ROOT / pkg).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT).parts
            name = ".".join(parts if pkg == "auvfleet" else ("auvfleet", *parts))
            assert name in packaged, f"pyproject.toml does not package {name} ({init.parent.relative_to(ROOT)}/)"
    # and it claims no other top-level name
    assert {name.split(".")[0] for name in packaged} == {"auvfleet"}
