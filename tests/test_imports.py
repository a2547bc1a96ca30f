"""How the packages import each other: no cycle among the modules of `real/` and `realctl/`, the
report layer below the plain functions, and a CLI that imports nothing heavy to answer --help.

The cycle check reads every import statement, top-level and inside functions alike: an import
moved into a function still closes a cycle at run time, so "dodging" one that way fails here too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("real", "realctl")


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skip


def import_graph(root: Path) -> dict[str, dict[str, int]]:
    """module -> {imported module of the two packages: line of the first such import}.

    ``from a.b import c`` counts as importing ``a.b.c`` when that is a module, else ``a.b``. An
    edge to a package a module itself lives in is left out: Python runs the package's
    ``__init__`` first anyway, so it closes no cycle of its own.
    """
    mods = _modules(root)

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, dict[str, int]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        skip = _type_checking_only(tree)
        edges: dict[str, int] = {}
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        pkg = pkg.rpartition(".")[0]
                    base = f"{pkg}.{base}" if base else pkg
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in mods else resolve(base)
                    for a in node.names
                ]
            for t in targets:
                if t and t != mod and not mod.startswith(t + "."):
                    edges.setdefault(t, node.lineno)
        graph[mod] = edges
    return graph


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One cycle (a closed path of modules) per strongly connected component that has one."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm; the graphs are a few hundred nodes
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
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
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:  # a shortest closed path through the component's first module
        members, start = set(comp), min(comp)
        paths, seen = [[start]], {start}
        while paths:
            path = paths.pop(0)
            nxt = [w for w in sorted(graph[path[-1]]) if w in members]
            if start in nxt:
                cycles.append([*path, start])
                break
            for w in nxt:
                if w not in seen:
                    seen.add(w)
                    paths.append([*path, w])
    return cycles


def _describe(graph: dict[str, dict[str, int]], cycle: list[str]) -> str:
    return (
        " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:], strict=False))
        + f" -> {cycle[-1]}"
    )


def test_no_import_cycle_among_the_packages():
    graph = import_graph(ROOT)
    assert len(graph) > 50  # the walk found the packages
    cycles = find_cycles(graph)
    assert not cycles, "\n".join(_describe(graph, c) for c in cycles)


def test_the_cycle_finder_sees_a_cycle_hidden_in_a_function(tmp_path):
    """The check above would pass on any graph if the walk missed imports: a two-module cycle,
    one side imported inside a function (the usual dodge), a relative import and a
    TYPE_CHECKING-only import must come out as exactly one cycle."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "realctl" / "sub").mkdir()
    (tmp_path / "realctl" / "sub" / "__init__.py").write_text("")
    (tmp_path / "realctl" / "a.py").write_text("from realctl.sub import b\n")
    (tmp_path / "realctl" / "sub" / "b.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from realctl import c\n"
        "def f():\n    from .. import a\n"
    )
    (tmp_path / "realctl" / "c.py").write_text("import realctl.sub.b\n")
    (tmp_path / "real" / "d.py").write_text("import os\nfrom real import e\n")
    (tmp_path / "real" / "e.py").write_text("x = 1\n")
    graph = import_graph(tmp_path)
    assert graph["realctl.sub.b"] == {"realctl.a": 5}  # c is TYPE_CHECKING only
    assert find_cycles(graph) == [["realctl.a", "realctl.sub.b", "realctl.a"]]


def test_the_report_layer_does_not_import_the_plain_functions_or_the_cli():
    """`realctl/report/` sits below `api`, `reproduce`, `report_all` and `robustness` (which call
    it) and the CLI: a report module importing them puts the layers in a circle again."""
    above = (
        "realctl.api",
        "realctl.reproduce",
        "realctl.report_all",
        "realctl.robustness",
        "realctl.cli",
    )
    graph = import_graph(ROOT)
    bad = [
        f"{mod} imports {t} (line {line})"
        for mod, edges in graph.items()
        if mod == "realctl.report" or mod.startswith("realctl.report.")
        for t, line in edges.items()
        if t.startswith(above)
    ]
    assert not bad, bad


# rich is left out: typer draws --help with it
HEAVY = ("torch", "mlflow", "pandas", "matplotlib", "numpy", "scipy")


def test_the_cli_entry_point_imports_nothing_heavy():
    """`realctl --help` and `--version` import only typer and realctl's own light modules; a
    command imports what it needs when it runs (mlflow alone is seconds of imports)."""
    code = (
        "import sys, realctl.cli.main\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert res.stdout.strip() == "[]", res.stdout + res.stderr


def test_help_and_version_answer_without_importing_anything_heavy():
    """The same through the real entry point: --help of the app and of a command, --version."""
    for args in (["--help"], ["run", "--help"], ["report", "fig2", "--help"], ["--version"]):
        code = (
            "import sys\n"
            "from realctl.cli.main import app\n"
            f"try:\n    app({args!r})\n"
            "except SystemExit as e:\n    code = e.code\n"
            f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))\n"
            "print('HEAVY', heavy, code, file=sys.stderr)\n"
        )
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
        assert "HEAVY [] 0" in res.stderr, (args, res.stdout[-500:], res.stderr[-2000:])


def _third_party_importers(root: Path, package: str) -> dict[str, int]:
    """realctl module -> line of its first (executed, not TYPE_CHECKING) import of `package`."""
    out: dict[str, int] = {}
    for mod, path in _modules(root).items():
        tree = ast.parse(path.read_text(), str(path))
        skip = _type_checking_only(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            if any(n == package or n.startswith(package + ".") for n in names):
                out.setdefault(mod, node.lineno)
    return out


def test_only_the_store_imports_mlflow():
    """Every read and write of the tracking store goes through `realctl.store` (clients,
    entities, errors, the fork server's preload); `realctl.ui_app` wraps MLflow's own server."""
    importers = _third_party_importers(ROOT, "mlflow")
    assert set(importers) == {"realctl.store", "realctl.ui_app"}, importers


def test_the_grid_name_frozenlake_is_spelled_only_in_the_report_registry():
    """Every env-keyed table of realctl derives from the registries (issue 43): the literal
    "frozenlake" stands only where a report's grids and claims are declared."""
    root = Path(__file__).resolve().parents[1] / "realctl"
    hits = sorted(
        str(p.relative_to(root)) for p in root.rglob("*.py") if '"frozenlake"' in p.read_text()
    )
    assert hits == ["report/registry.py"], hits
