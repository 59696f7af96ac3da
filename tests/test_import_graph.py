"""No import cycle among the modules of the hardmount package.

The graph is read from the source with ``ast``: every ``import`` and ``from ... import``
of a hardmount module, at module level and inside functions alike (a function-level
import only defers a cycle, it does not remove one). ``from . import x`` counts as an
import of the submodule ``x`` where one exists. The package itself (``__init__.py``)
re-exports the public names of its modules: a module that takes names from it
(``from hardmount import x``, or ``import hardmount as hm`` and ``hm.x``) imports the
module that defines each, and the package only for a name it defines itself.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "hardmount"

#: Cycles known and allowed for now, each exactly as it is (a new module in one fails).
#: plant_forms <-> realization, both imports inside functions: realization's functions take
#: every form plant_forms.as_state_space takes, and to_modal's refusals try minreal and
#: balred before they name them. It goes when as_state_space moves below realization or the
#: refusal's advice above it; the test fails once it has gone, so that the entry is removed.
KNOWN_CYCLES = [{"hardmount.plant_forms", "hardmount.realization"}]


def _module_name(path: Path) -> str:
    parts = ("hardmount", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    """Python modules, and extension modules (hardmount._core) by their stubs or binaries."""
    found = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
    for p in sorted([*PACKAGE.rglob("*.pyi"), *PACKAGE.rglob("*.so"), *PACKAGE.rglob("*.pyd")]):
        found.setdefault(_module_name(p.with_name(p.name.split(".")[0] + ".py")), p)
    return found


def _reexports(modules: dict) -> dict[str, str]:
    """name -> the module it comes from, for the names the package's __init__ imports."""
    out = {}
    for node in ast.parse(modules["hardmount"].read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            base = "hardmount" + (f".{node.module}" if node.module else "")
            for a in node.names:
                out[a.asname or a.name] = f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
    return out


def _resolve(name: str, modules: dict) -> str | None:
    """``name`` or its nearest enclosing package among hardmount's modules."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module -> the hardmount modules it imports."""
    modules = _modules()
    names = _reexports(modules)
    graph = {}
    for name, path in modules.items():
        if path.suffix != ".py":
            graph[name] = set()
            continue
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(), str(path))
        edges, aliases = set(), set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.split(".")[0] == "hardmount"]
                aliases |= {a.asname or a.name for a in node.names if a.name == "hardmount"}
                targets = [t for t in targets if t != "hardmount"]  # through its attributes, below
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[:len(base) - (node.level - 1)]
                    base = ".".join(base + ([node.module] if node.module else []))
                elif node.module and node.module.split(".")[0] == "hardmount":
                    base = node.module
                else:
                    continue
                targets = []
                for a in node.names:
                    if f"{base}.{a.name}" in modules:
                        targets.append(f"{base}.{a.name}")
                    elif base == "hardmount":
                        targets.append(names.get(a.name, base))
                    else:
                        targets.append(base)
            else:
                continue
            edges |= {t for t in (_resolve(t, modules) for t in targets) if t is not None}
        for node in ast.walk(tree):  # hm.x where hm is the package
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                sub = f"hardmount.{node.attr}"
                edges.add(sub if sub in modules else names.get(node.attr, "hardmount"))
        graph[name] = edges - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _edges_within(graph, comp):
    return sorted(f"{m} -> {t}" for m in comp for t in graph[m] if t in comp)


def test_no_import_cycle():
    graph = import_graph()
    found = [c for c in cycles(graph) if set(c) not in KNOWN_CYCLES]
    assert not found, "import cycles: " + "; ".join(", ".join(_edges_within(graph, c)) for c in found)


def test_known_cycles_are_still_there():
    """An allowed cycle that has been broken fails here: remove its entry instead."""
    found = [set(c) for c in cycles(import_graph())]
    assert all(c in found for c in KNOWN_CYCLES)


def test_the_graph_sees_function_level_and_relative_imports():
    """The reader finds what it is meant to: cli's function-level import of export, a
    relative import from a subpackage (selftuning.design -> plant), the extension module,
    a name taken through the package (simulate's hm.discrete_plant), and a cycle when one
    is made."""
    graph = import_graph()
    assert "hardmount.export" in graph["hardmount.cli"]
    assert "hardmount.plant" in graph["hardmount.selftuning.design"]
    assert "hardmount._core" in graph["hardmount.export"]
    assert "hardmount.selftuning.design" in graph["hardmount.selftuning.simulate"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
