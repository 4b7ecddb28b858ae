"""The layers only look down (issue 25): plant < controller < build_scripts < ssp. A module imports its own
layer or lower ones, at module level and inside functions alike (a function-level import that runs upward is
still upward), and no set of modules imports itself round in a loop. Read from the source (ast), so every
import counts, the relative ones resolved, whether or not it ever runs."""

from __future__ import annotations

import ast
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The layers, lowest first: the folders on disk. PREFIX is the import namespace they are installed under;
# when the project becomes `fivebar.plant`, `fivebar.controller`, ... (issue 28) it becomes "fivebar." and
# nothing else here changes.
LAYERS = ("plant", "controller", "build_scripts", "ssp")
PREFIX = "fivebar."


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return PREFIX + ".".join(parts)


def modules() -> dict[str, Path]:
    """Every module of every layer: dotted name -> file."""
    return {_module_name(p): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules `name` imports, anywhere in its file (`from pkg import mod` counts as pkg.mod)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the package, up level - 1
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # `from pkg import sub` names the submodule: the edge is to it, not to pkg/__init__ (which a package
            # runs first, and which may itself import its submodules: that is a package, not a loop)
            subs = [f"{module}.{a.name}" for a in node.names if f"{module}.{a.name}" in known]
            rest = [a for a in node.names if f"{module}.{a.name}" not in known]
            targets = subs + ([module] if rest or not subs else [])
        else:
            continue
        for t in targets:
            while t and t not in known:  # a name inside a module: the module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def layer_of(name: str) -> int:
    return LAYERS.index(name[len(PREFIX):].split(".")[0])


@lru_cache(maxsize=1)
def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(name, path, set(mods)) for name, path in mods.items()}


def upward_edges(g: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, deps in g.items() for b in deps if layer_of(b) > layer_of(a))


def cycles(g: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan), each an import loop."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_walk_sees_every_kind_of_import():
    """The walk finds module-level, function-level and relative imports (else the contract proves nothing)."""
    g = graph()
    assert f"{PREFIX}plant.exit_codes" in g[f"{PREFIX}plant.cli_args"]  # module level
    assert f"{PREFIX}plant.params" in g[f"{PREFIX}plant.cli_args"]  # inside a function
    relative = [n for n, p in modules().items() if "from ." in p.read_text()]
    for name in relative:  # every relative import resolves to a project module
        path = modules()[name]
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.ImportFrom) and n.level for n in ast.walk(tree))
        assert g[name], name


def test_no_module_imports_a_higher_layer():
    up = [e for e in upward_edges(graph())]
    assert up == [], "upward imports (module -> what it imports):\n" + "\n".join(f"  {a} -> {b}" for a, b in up)


def test_no_import_loop():
    loops = [c for c in cycles(graph())]
    assert loops == [], "import loops:\n" + "\n".join("  " + " <-> ".join(sorted(c)) for c in loops)


def _reach(g: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for m in g.get(todo.pop(), ()):
            if m not in seen:
                seen.add(m)
                todo.append(m)
    return seen


def test_the_checker_shares_only_the_plant_with_the_planner():
    """controller.checker is the planner's independent judge: what both import (directly or not) is the plant's
    model alone, never a planner module."""
    g = graph()
    checker, planner = f"{PREFIX}controller.checker", f"{PREFIX}controller.planner"
    shared = (_reach(g, checker) | {checker}) & (_reach(g, planner) | {planner})
    assert sorted(m for m in shared if layer_of(m) != 0) == []


def test_every_package_folder_is_installed_under_the_namespace():
    """pyproject lists the packages by their import names (the package-dir mapping cannot be discovered): every
    folder of the layers with an __init__.py is there, and nothing else."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {PREFIX + ".".join(p.parent.relative_to(ROOT).parts)
               for layer in LAYERS for p in (ROOT / layer).rglob("__init__.py")}
    assert set(cfg["packages"]) == folders
    assert cfg["package-dir"] == {PREFIX + layer: layer for layer in LAYERS}
