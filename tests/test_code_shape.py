"""The shape of the code issue 26 asks for: short functions, short hot-path signatures.

Read from the sources with :mod:`ast` (nothing is imported): a function of the hot
path is one numba compiles (decorated with the package's jit decorators or
``numba.njit``) or one of the modules whose functions numba-cuda compiles (the GPU
backend); ``self`` and ``cls`` count as arguments like any other.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "quadblf"
JIT_DECORATORS = {"kernel", "inline_kernel", "loop_kernel", "engine", "jit", "njit", "law"}
DEVICE_MODULES = {"sim/gpu.py"}  # compiled for the device as a whole
MAX_ARGS = 12
MAX_LINES = 120


def _functions() -> list[tuple[str, ast.FunctionDef]]:
    out = []
    for f in sorted(SRC.rglob("*.py")):
        rel = f.relative_to(SRC).as_posix()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                out.append((rel, node))
    return out


def _decorator_names(node: ast.FunctionDef) -> set[str]:
    names = set()
    for d in node.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        names.add(d.attr if isinstance(d, ast.Attribute) else getattr(d, "id", ""))
    return names


def _n_args(node: ast.FunctionDef) -> int:
    a = node.args
    return len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)


def _hot(rel: str, node: ast.FunctionDef) -> bool:
    return bool(_decorator_names(node) & JIT_DECORATORS) or rel in DEVICE_MODULES


def test_no_hot_path_function_takes_more_than_12_arguments():
    wide = [
        f"{rel}:{node.lineno} {node.name} ({_n_args(node)} arguments)"
        for rel, node in _functions()
        if _hot(rel, node) and _n_args(node) > MAX_ARGS
    ]
    assert not wide, "\n".join(wide)


def test_the_hot_path_is_found():
    # the check above sees the kernels it is about (a decorator renamed would empty it)
    hot = {node.name for rel, node in _functions() if _hot(rel, node)}
    assert {"_run_loop", "_rk4_step", "_stage", "_sample", "step_kernel"} <= hot
    assert {"blf_eval", "metrics_row", "_cuda_batch_kernel", "_step_one"} <= hot


def test_the_argument_count_counts_every_kind_of_argument():
    node = ast.parse("def f(a, /, b, *c, d, **e): pass").body[0]
    assert isinstance(node, ast.FunctionDef) and _n_args(node) == 5


def test_every_law_and_its_call_site_take_the_one_law_signature():
    # issue 26: the law's signature is stated once (quadblf.layout.controller.LAW_ARGUMENTS);
    # each definition is read here, by name and order
    import inspect

    from quadblf.control import dispatch, registry
    from quadblf.layout.controller import LAW_ARGUMENTS, LAW_SCALARS

    def names(fn):
        return tuple(inspect.signature(getattr(fn, "py_func", fn)).parameters)

    sites = {"dispatch.controller_eval": dispatch.controller_eval}
    sites["dispatch._unbound_law"] = dispatch._unbound_law
    for name in registry.names():
        sites[f"{name} law"] = registry.get(name).kernels().law
    wrong = {k: names(f) for k, f in sites.items() if names(f) != LAW_ARGUMENTS}
    assert not wrong, wrong
    assert set(LAW_SCALARS) <= set(LAW_ARGUMENTS)


def test_no_function_is_longer_than_120_lines():
    long = [
        f"{rel}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for rel, node in _functions()
        if node.end_lineno - node.lineno + 1 > MAX_LINES
    ]
    assert not long, "\n".join(long)
