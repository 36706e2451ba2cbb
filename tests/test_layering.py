"""The package's floors (docs/ARCHITECTURE.md), checked on the source with ``ast``: every
``import`` of ``mi_hypertex`` code (module level or inside a function) goes to the same
floor or a lower one, the units of one floor import each other without cycles, modules
import each other without cycles, and only ``commands/`` and ``cli.py`` name the CLI.

A new top-level module or package must be given a floor in :data:`FLOORS`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "mi_hypertex"

#: Units (sub-packages and top-level modules of mi_hypertex), lowest floor first.
#: "__init__" is the package itself (variant selection, plugin registration).
FLOORS: tuple[tuple[str, ...], ...] = (
    # helpers without the paper's maths or Mitsuba plugins
    ("_env", "numerics", "atomic", "validation", "guard", "scene_params", "images",
     "extras", "resources", "splat"),
    ("noise", "geometry", "tracking"),          # N, skeletons/skins/meshes, free paths
    ("field",),                                 # H, S, Φ, W, σ, bounds, majorants
    ("deform", "surface", "bake", "export"),    # Ω, extracted surfaces, baked volumes
    ("plugins",),                               # Mitsuba plugins: no maths of their own
    ("__init__", "scene"),                      # the package's front door, scene loading
    ("anim", "fit"),                            # applications on loaded scenes
    ("commands",),                              # the sub-commands of mi-hypertex
    ("cli",),                                   # the dispatcher
)
FLOOR = {unit: k for k, units in enumerate(FLOORS) for unit in units}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _resolve(name: str) -> str:
    """The module ``name`` denotes (``pkg.attr`` → ``pkg`` when attr is no module)."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _imports(module: str) -> list[tuple[str, int]]:
    """(imported mi_hypertex module, line) of every import statement in ``module``."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        out += [(_resolve(t), node.lineno) for t in targets
                if t == "mi_hypertex" or t.startswith("mi_hypertex.")]
    return out


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


EDGES = {m: _imports(m) for m in MODULES}


def test_every_unit_has_a_floor():
    missing = sorted({_unit(m) for m in MODULES} - set(FLOOR))
    assert not missing, (f"give {missing} a floor in tests/test_layering.py FLOORS "
                         "(and docs/ARCHITECTURE.md)")


def test_no_lower_floor_imports_a_higher_one():
    bad = sorted({f"{MODULES[m].relative_to(PKG.parent)}:{line} imports {t} ({_unit(m)} "
                  f"is floor {FLOOR[_unit(m)]}, {_unit(t)} floor {FLOOR[_unit(t)]})"
                  for m, edges in EDGES.items() for t, line in edges
                  if _unit(m) in FLOOR and _unit(t) in FLOOR
                  and FLOOR[_unit(t)] > FLOOR[_unit(m)]})
    assert not bad, "\n".join(bad)


def test_only_the_command_line_imports_the_cli():
    bad = sorted({f"{MODULES[m].relative_to(PKG.parent)}:{line} imports {t}"
                  for m, edges in EDGES.items() for t, line in edges
                  if _unit(t) == "cli" and _unit(m) not in ("cli", "commands")})
    assert not bad, "\n".join(bad)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (a list of nodes, first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_units_import_each_other_without_cycles():
    graph = {}
    for m, edges in EDGES.items():
        graph.setdefault(_unit(m), set()).update(
            _unit(t) for t, _ in edges if _unit(t) != _unit(m))
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


@pytest.mark.parametrize("package", sorted({_unit(m) for m in MODULES
                                            if MODULES[m].name == "__init__.py"
                                            and m != "mi_hypertex"}))
def test_modules_of_a_package_import_each_other_without_cycles(package):
    # a package's __init__ re-exports its modules: it is left out of its own graph
    inside = {m for m in MODULES if _unit(m) == package and m != f"mi_hypertex.{package}"}
    graph = {m: {t for t, _ in EDGES[m] if t in inside and t != m} for m in inside}
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_test_modules_import_helpers_not_each_other():
    # shared fixtures live in tests/helpers.py (or conftest.py), not in a test module
    tests = PKG.parent / "tests"
    bad = []
    for path in sorted(tests.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"tests/{path.name}:{node.lineno} imports {n}" for n in names
                    if n.split(".")[0].startswith("test_")]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_imports():
    # guard against a checker that finds nothing: known edges and a known cycle
    units = {(_unit(m), _unit(t)) for m, edges in EDGES.items() for t, _ in edges}
    assert {("field", "noise"), ("plugins", "field"), ("cli", "commands")} <= units
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
