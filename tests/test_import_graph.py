"""quadblf's modules import each other without cycles and never upwards, deferred imports
included.

The graph is read from the sources with ``ast``: every ``import`` and ``from ...
import`` anywhere in a module (inside functions too), except under
``if TYPE_CHECKING:``. A module's implicit import of its own packages is not an edge.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "quadblf"


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = list(f.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _imports(tree: ast.AST):
    """Import nodes of a module, skipping ``if TYPE_CHECKING:`` bodies."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        package = m.split(".") if f.name == "__init__.py" else m.split(".")[:-1]
        for node in _imports(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = package[: len(package) - node.level + 1] if node.level else []
                name = ".".join(base + ([node.module] if node.module else []))
                subs = [f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in mods]
                targets = subs + ([name] if len(subs) < len(node.names) else [])
            for t in targets:
                if t in mods and t != m and not m.startswith(t + "."):
                    graph[m].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


# The layers, lowest first (docs/design.md, "Architecture"). A module may import modules
# of its own layer or below, never one above; the longest matching prefix gives the layer.
LAYERS: tuple[tuple[str, ...], ...] = (
    # 0: foundation, importing nothing of quadblf's above it
    (
        "quadblf.errors",
        "quadblf._names",
        "quadblf._text",
        "quadblf._layout",
        "quadblf.layout",
        "quadblf._compile.jit",
        "quadblf._compile.specialize",
        "quadblf._compile.cache",
        "quadblf._registry",
        "quadblf.files",
        "quadblf.budget",
        "quadblf.interrupts",
        "quadblf.plugins",
    ),
    ("quadblf.model",),  # 1: parameters, dynamics, wind, disturbances, bounds
    ("quadblf.references",),  # 2
    ("quadblf.control",),  # 3
    ("quadblf.results",),  # 4: statuses, metrics, result objects and their files
    ("quadblf.sim",),  # 5: the simulators
    # 6: what drives the simulators: compile warm-up, envs, configs, figures, bridges
    (
        "quadblf._compile.progress",
        "quadblf._compile.warmup",
        "quadblf.envs",
        "quadblf.config",
        "quadblf.plots",
        "quadblf.animation",
        "quadblf.bridges",
    ),
    ("quadblf.sweep",),  # 7
    ("quadblf.tune", "quadblf.experiments", "quadblf.certify"),  # 8
    ("quadblf.cli", "quadblf.__main__"),  # 9
    ("quadblf",),  # 10: the package's public names
)


def layer(module: str) -> int:
    """The layer of ``module``: that of the longest prefix in :data:`LAYERS`."""
    best, where = -1, -1
    for k, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, where = len(p), k
    assert where >= 0, module
    return where


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Edges from a module to one of a higher layer."""
    return sorted((m, t) for m, ts in graph.items() for t in ts if layer(t) > layer(m))


def test_the_graph_sees_deferred_imports():
    # a known deferred import: the CLI imports the simulator inside a function
    assert "quadblf.sim.single" in import_graph()["quadblf.cli"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_no_import_cycles():
    assert cycles(import_graph()) == []


def test_layers_are_ordered_by_prefix():
    assert layer("quadblf.model.dynamics") == 1
    assert layer("quadblf._compile.warmup") == 6 > layer("quadblf._compile.jit") == 0
    assert layer("quadblf") == len(LAYERS) - 1
    assert upward({"quadblf.results.metrics": {"quadblf.sim.single"}}) == [
        ("quadblf.results.metrics", "quadblf.sim.single")
    ]
    assert upward({"quadblf.sim.single": {"quadblf.results.metrics"}}) == []


def test_no_module_imports_a_higher_layer():
    """No arrow runs back up (deferred imports too): e.g. the results never call the
    simulators, the model never knows of controllers."""
    assert upward(import_graph()) == []


def test_every_subpackage_says_what_it_owns_and_may_import():
    for init in ROOT.rglob("__init__.py"):
        if init.parent == ROOT:
            continue
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert doc, f"{init.relative_to(ROOT)} has no docstring"
        assert "import" in doc, f"{init.relative_to(ROOT)}: say what it may import"
