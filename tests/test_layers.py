"""The package's layers: no import cycle, every wing imports only wings below it, applications only the public face.

Every module of ``warp_etaik`` (and of ``warp_etaik.kernels``) is parsed with :mod:`ast`; every import, at module
level or inside a function, relative or absolute, is an edge of the graph. The declared order (also in
``docs/design.md``, "Layers"), lowest first:

``kernels < core < model < time < optim < ik < plan < sim < face < apps``

``face`` is the public face: ``warp_etaik/__init__.py`` and its facade modules (``time``, ``plan``, ``sim``, ``model``,
``utils``).
A module may import its own wing and the wings below it; an application (``warp_etaik.apps``) imports only the
public face (the device code of ``warp_etaik.kernels`` included) and the other applications.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = "warp_etaik"
SOURCES = {PACKAGE: ROOT / "warp_etaik", f"{PACKAGE}.kernels": ROOT / "kernels"}

#: The layers, lowest first.
ORDER = ("kernels", "core", "model", "time", "optim", "ik", "plan", "sim", "face", "apps")
RANK = {name: i for i, name in enumerate(ORDER)}
#: What an application may import besides other applications.
APP_IMPORTS = ("face", "kernels")


def module_files() -> dict[str, pathlib.Path]:
    """Dotted module name -> file, for every module of the package (kernels included)."""
    out = {}
    for prefix, folder in SOURCES.items():
        for f in sorted(folder.rglob("*.py")):
            parts = list(f.relative_to(folder).with_suffix("").parts)
            if prefix == PACKAGE and parts[:1] == ["kernels"]:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([prefix, *parts])] = f
    return out


def imports_of(name: str, source: str, is_package: bool, modules) -> set[str]:
    """The package's modules that module ``name`` imports (anywhere in its body)."""
    package = name if is_package else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # ``from pkg import mod`` imports the module ``pkg.mod``; ``from pkg import name`` the package
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # ``import a.b.c`` of a module the package does not hold: its package
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    return {
        m: imports_of(m, f.read_text(encoding="utf-8"), f.name == "__init__.py", modules) for m, f in modules.items()
    }


def layer_of(module: str) -> str:
    """The layer that holds ``module``."""
    parts = module.split(".")
    if parts[:2] == [PACKAGE, "kernels"]:
        return "kernels"
    if parts[:2] == [PACKAGE, "apps"]:
        return "apps"
    if parts == [PACKAGE, "_src"]:
        return "core"  # the wings' folder: an empty package, lowest
    if parts[:2] == [PACKAGE, "_src"]:
        if len(parts) < 3 or parts[2] not in RANK:
            raise AssertionError(f"{module} is in no wing of {PACKAGE}._src (wings: {ORDER[1:-2]})")
        return parts[2]
    return "face"


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (its modules, the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Every edge that goes up the declared order, or from an application past the public face."""
    bad = []
    for m, targets in sorted(graph.items()):
        a = layer_of(m)
        for t in sorted(targets):
            b = layer_of(t)
            if a == "apps":
                if b not in APP_IMPORTS + ("apps",):
                    bad.append(f"{m} -> {t}: an application imports only the public face")
            elif RANK[b] > RANK[a]:
                bad.append(f"{m} ({a}) -> {t} ({b}): upward")
    return bad


# ---------------------------------------------------------------------------


def test_graph_covers_the_package():
    graph = import_graph()
    assert f"{PACKAGE}.apps.cli" in graph and f"{PACKAGE}.kernels.fk" in graph
    assert graph[PACKAGE], "the public face imports the library"
    for m in graph:
        layer_of(m)  # every module is in a declared layer


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_go_down_the_layers():
    bad = layer_violations(import_graph())
    assert not bad, "\n".join(bad)


# the checks themselves, on synthetic graphs


def test_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_finds_upward_and_app_edges():
    p = PACKAGE
    g = {
        f"{p}._src.model.system": {f"{p}._src.ik.costs", f"{p}._src.core.checks"},  # up, down
        f"{p}._src.ik.costs": {f"{p}.kernels.cost"},
        f"{p}.apps.scan": {f"{p}._src.ik.solver", f"{p}", f"{p}.time", f"{p}.apps.plots"},
    }
    assert layer_violations(g) == [
        f"{p}._src.model.system (model) -> {p}._src.ik.costs (ik): upward",
        f"{p}.apps.scan -> {p}._src.ik.solver: an application imports only the public face",
    ]
    with pytest.raises(AssertionError, match="in no wing"):
        layer_of(f"{p}._src.misc")


def test_reads_every_kind_of_import():
    modules = {
        f"{PACKAGE}{s}"
        for s in (
            "",
            "._src",
            "._src.ik",
            "._src.ik.solver",
            "._src.model",
            "._src.model.system",
            "._src.core",
            "._src.core.files",
            ".time",
        )
    }
    src = (
        "from ..model.system import DualArmSystem\n"
        "def f():\n"
        "    from ..core import files\n"
        "    import warp_etaik.time\n"
        "    import numpy\n"
    )
    got = imports_of(f"{PACKAGE}._src.ik.solver", src, False, modules)
    assert got == {f"{PACKAGE}._src.model.system", f"{PACKAGE}._src.core.files", f"{PACKAGE}.time"}


def test_no_package_hides_one_of_its_modules():
    """A package's ``__init__`` imports no name that is also one of its modules' (``from .simulate import
    simulate`` would make ``from warp_etaik._src.sim import simulate`` the function, not the module)."""
    bad = []
    for folder in SOURCES.values():
        for init in sorted(folder.rglob("__init__.py")):
            modules = {p.stem for p in init.parent.glob("*.py")} | {p.name for p in init.parent.iterdir() if p.is_dir()}
            for node in ast.parse(init.read_text(encoding="utf-8")).body:
                if isinstance(node, ast.ImportFrom) and node.module is not None:
                    bad += [f"{init}: {a.asname or a.name}" for a in node.names if (a.asname or a.name) in modules]
    assert not bad, bad
