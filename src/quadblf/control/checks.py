"""Checks of a controller class from outside the package, made when it is registered.

:func:`quadblf.control.register` calls :func:`check_definition` for a class that is
not quadblf's own (those are held to their contract by the package's tests): the
methods and attributes the simulator needs are there, the law is compiled and takes
the law's eleven arguments, the class builds with no arguments, and a **probe call**
of the law, interpreted (its Python function, no numba), returns ``(code, axis,
value)`` and writes nothing past the end of ``u_out``, ``xcdot`` or ``diag``. The
compiled law indexes its arrays unchecked, so a write past their end would corrupt
the simulator's memory silently; in the probe the output arrays are views of buffers
one entry longer, so a write past their end from Python raises and one from a
compiled helper the law calls changes the entry past the end, which is checked.

A mistake raises :class:`~quadblf.errors.ControllerDefinitionError`, at most three
lines naming the user's file, line and function. :func:`compile_error` turns
numba's typing error for a user's law (a compile error, not a numerical failure)
into the same kind of message, keeping numba's as its ``__cause__``.
"""

from __future__ import annotations

import inspect
import math
import os
import re
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from .. import _layout as L
from ..errors import ControllerDefinitionError, is_number
from ..layout import controller as layout_controller
from ..model.parameters import MAMBO

__all__ = ["check_definition", "compile_error", "definition_site", "user_law_errors"]

LAW_ARGUMENTS = layout_controller.LAW_ARGUMENTS
"""The arguments of a law, in order (:data:`quadblf.layout.controller.LAW_ARGUMENTS`)."""

_SENTINEL = -7.291e303
"""Fills the entry past the end of each output array of the probe; a law never writes it."""

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _py_func(fn: Any) -> Any:
    return getattr(fn, "py_func", fn)


def _shown(path: str) -> str:
    """``path`` relative to the working folder when it lies inside it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive (Windows)
        return path
    return path if rel.startswith("..") else rel


def definition_site(obj: Any) -> str:
    """``"file:line: name"`` of a function or class (the user's, in messages)."""
    fn = _py_func(obj)
    name = getattr(fn, "__qualname__", None) or repr(fn)
    name = name.split("__in_")[0]  # the qualified name numba caches a plugin's kernel under
    try:
        path = inspect.getsourcefile(fn) or "<unknown file>"
        line = inspect.getsourcelines(fn)[1]
    except (OSError, TypeError):  # a class of a module not in sys.modules, say
        code = getattr(fn, "__code__", None)
        if code is not None:
            path, line = code.co_filename, code.co_firstlineno
        else:
            path, line = _caller_outside_quadblf()
    return f"{_shown(path)}:{line}: {name}"


def _caller_outside_quadblf() -> tuple[str, int]:
    """File and line of the innermost caller outside quadblf and the import machinery:
    where the user's file applies ``@register``."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for frame in reversed(traceback.extract_stack()):
        f = os.path.abspath(frame.filename)
        if not f.startswith(package + os.sep) and not frame.filename.startswith("<"):
            return frame.filename, frame.lineno or 0
    return "<unknown file>", 0


def _raising_site(exc: BaseException, fn: Any) -> str:
    """``"file:line: function"`` of the innermost frame of ``exc`` in ``fn``'s file, else
    ``fn``'s own site."""
    home = getattr(getattr(_py_func(fn), "__code__", None), "co_filename", None)
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == home]
    if not frames:
        return definition_site(fn)
    f = frames[-1]
    return f"{_shown(f.filename)}:{f.lineno}: {f.name}"


def _one_line(exc: BaseException) -> str:
    text = " ".join(_ANSI.sub("", str(exc)).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


class _Probe(np.ndarray):
    """An output array of the probe: refuses an index past its declared length by name."""

    probe_name: str = ""

    def __array_finalize__(self, obj: Any) -> None:
        self.probe_name = getattr(obj, "probe_name", "")

    def _check(self, key: Any, verb: str) -> None:
        k = key[0] if isinstance(key, tuple) and len(key) == 1 else key
        if isinstance(k, int | np.integer) and not -self.size <= int(k) < self.size:
            raise _PastEnd(f"{verb} {self.probe_name}[{int(k)}], past its end", self)

    def __getitem__(self, key: Any) -> Any:
        self._check(key, "reads")
        return super().__getitem__(key)

    def __setitem__(self, key: Any, value: Any) -> None:
        self._check(key, "writes")
        super().__setitem__(key, value)


class _PastEnd(IndexError):
    def __init__(self, what: str, array: _Probe) -> None:
        super().__init__(what)
        self.array = array


_HOW_LONG = {
    "u_out": "4 entries: u_out[command.U1] .. u_out[command.U4]",
    "diag": f"{L.ND} entries, the names of quadblf.layout.diagnostics",
}


def _guarded(name: str, n: int) -> tuple[np.ndarray, _Probe]:
    """A buffer of ``n + 1`` entries and the probe array of its first ``n``."""
    buf = np.zeros(n + 1)
    buf[n] = _SENTINEL
    view = buf[:n].view(_Probe)
    view.probe_name = name
    return buf, view


def _probe_inputs(ctrl: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``C, x, xc, r`` of the probe: the controller packed for the Mambo, a state near
    hover slightly off a reference sample with every slot set (none of them a
    degenerate zero), the controller's initial states."""
    C = ctrl.pack(MAMBO)
    x = np.array([0.02, -0.01, -0.015, 0.02, 0.03, 0.01, 0.95, 0.02, 0.08, -0.03, -0.04, 0.01])
    r = np.zeros(L.NREF)
    for k, v in enumerate((0.1, 0.05, 0.02, -0.01, 0.005)):  # x, y, z and four derivatives each
        r[L.REF_X + k], r[L.REF_Y + k], r[L.REF_Z + k] = v, -0.5 * v, (1.0 if k == 0 else 0.0)
    r[L.REF_PSI], r[L.REF_PSI + 1] = 0.05, 0.01
    n = max(ctrl.n_states, 1)
    xc = np.zeros(n)
    if ctrl.n_filter_states:
        xc[: ctrl.n_filter_states] = (0.01, 0.0, -0.01, 0.0)
    extra = np.asarray(ctrl.extra_initial_state(MAMBO), dtype=float)
    xc[ctrl.n_filter_states : ctrl.n_filter_states + extra.size] = extra
    return C, x, xc, r


def _probe_law(cls: Any, ctrl: Any) -> None:
    """Call the law's Python function at a sample and between samples; refuse a wrong
    return or a write past the end of an output array."""
    law = cls.law
    fn = _py_func(law)
    C, x, xc, r = _probe_inputs(ctrl)
    n = max(ctrl.n_states, 1)
    for at_sample in (True, False):
        outs = {
            name: _guarded(name, size)
            for name, size in (("u_out", 4), ("xcdot", n), ("diag", L.ND))
        }
        args: tuple[Any, ...] = (C, 0.5, x.copy(), xc.copy(), r, 0.0, np.zeros(4), at_sample)
        args += tuple(view for _, view in outs.values())
        try:
            with np.errstate(all="ignore"):
                out = fn(*args)
        except _PastEnd as exc:
            size = _HOW_LONG.get(exc.array.probe_name, f"{exc.array.size} entries (the states)")
            raise ControllerDefinitionError(
                _raising_site(exc, law),
                f"{exc} (at_sample={at_sample}): the simulator's array is shorter",
                f"{exc.array.probe_name} holds {size}",
            ) from None
        except Exception as exc:  # the user's law failing in Python: say where and why
            raise ControllerDefinitionError(
                _raising_site(exc, law),
                f"the law fails when called on a state near hover: {_one_line(exc)}",
            ) from exc
        for name, (buf, view) in outs.items():
            if buf[-1] != _SENTINEL:
                raise ControllerDefinitionError(
                    definition_site(law),
                    f"writes {name}[{view.size}], past its end (at_sample={at_sample})",
                    f"{name} holds {_HOW_LONG.get(name, f'{view.size} entries (the states)')}",
                )
        ok = isinstance(out, tuple) and len(out) == 3 and all(is_number(v) for v in out)
        if not ok:
            raise ControllerDefinitionError(
                definition_site(law),
                f"returns {_short(out)} (at_sample={at_sample}), not (code, axis, value)",
                "return (controller.OK, -1, 0.0), or (controller.BARRIER, axis, error)",
            )
        code = int(out[0])
        if code not in (layout_controller.OK, layout_controller.BARRIER):
            raise ControllerDefinitionError(
                definition_site(law),
                f"returns the code {code} (at_sample={at_sample})",
                "a law's code is controller.OK (0) or controller.BARRIER (1)",
            )


def _short(value: Any) -> str:
    text = repr(value) if not isinstance(value, np.ndarray) else f"an array of shape {value.shape}"
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:77] + "..."


def _probe_constraint(cls: Any, ctrl: Any) -> None:
    """Call the constraint hook's Python function once; it returns an int and writes
    nothing past the controller states."""
    hook = cls.constrain
    C, _, xc, _ = _probe_inputs(ctrl)
    buf, view = _guarded("xc", xc.size)
    view[:] = xc
    try:
        with np.errstate(all="ignore"):
            out = _py_func(hook)(C, view)
    except _PastEnd as exc:
        raise ControllerDefinitionError(
            _raising_site(exc, hook), f"{exc}", f"xc holds {xc.size} entries (the states)"
        ) from None
    except Exception as exc:
        raise ControllerDefinitionError(
            _raising_site(exc, hook), f"the constraint hook fails: {_one_line(exc)}"
        ) from exc
    if buf[-1] != _SENTINEL:
        raise ControllerDefinitionError(
            definition_site(hook), f"writes xc[{xc.size}], past its end", f"xc holds {xc.size}"
        )
    if not (is_number(out) and float(out) == math.floor(float(out))):
        raise ControllerDefinitionError(
            definition_site(hook),
            f"returns {_short(out)}, not the number of states it moved",
            "return an int (0 if it moved none)",
        )


def _compiled(fn: Any) -> bool:
    """Whether ``fn`` is a numba dispatcher (or anything, with numba's JIT disabled)."""
    from numba import config

    return hasattr(fn, "py_func") or bool(getattr(config, "DISABLE_JIT", False))


def _check_function(cls: type, attr: str, n_args: int, what: str) -> Any:
    fn = inspect.getattr_static(cls, attr, None)
    fn = getattr(fn, "__func__", fn)  # a staticmethod: its function
    if fn is None or not callable(fn):
        raise ControllerDefinitionError(
            definition_site(cls),
            f"{cls.__qualname__}.{attr} is {_short(fn)}, not {what}",
            f"set {attr} = staticmethod(f) of a function f decorated with @quadblf.control.law",
        )
    if not _compiled(fn):
        raise ControllerDefinitionError(
            definition_site(fn),
            f"{cls.__qualname__}.{attr} is not compiled",
            "decorate the function with @quadblf.control.law",
        )
    try:
        params = list(inspect.signature(_py_func(fn)).parameters.values())
    except (TypeError, ValueError):  # no signature to read: the probe call will tell
        return fn
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(positional) != n_args or len(positional) != len(params):
        args = ", ".join(LAW_ARGUMENTS) if n_args == len(LAW_ARGUMENTS) else "C, xc"
        raise ControllerDefinitionError(
            definition_site(fn),
            f"takes {len(params)} arguments; {what} takes {n_args}",
            f"({args})",
        )
    return fn


def check_definition(cls: Any) -> None:
    """Check a controller class from outside the package before it is registered.

    Parameters
    ----------
    cls : type
        A subclass of :class:`~quadblf.control.Controller`.

    Raises
    ------
    ControllerDefinitionError
        At most three lines naming the file, line and function of the first
        mistake found: a method left abstract, no compiled ``law`` (or
        ``constrain`` hook) with the right arguments, a class that does not build
        without arguments, or a probe call of the law (interpreted, on a state near
        hover, at a sample and between samples) that fails, returns anything but
        ``(code, axis, value)`` or writes past the end of ``u_out``, ``xcdot`` or
        ``diag``.
    """
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        raise ControllerDefinitionError(
            definition_site(cls),
            "does not define " + ", ".join(f"{m}()" for m in missing),
            "_pack_extra(self, C, vehicle) writes the gains into C[controller.EXTRA:]"
            if "_pack_extra" in missing
            else "",
        )
    _check_function(cls, "law", len(LAW_ARGUMENTS), "a law")
    if getattr(cls, "constrain", None) is not None:
        _check_function(cls, "constrain", 2, "a constraint hook")
    try:
        ctrl = cls()
        ctrl.pack(MAMBO)
    except Exception as exc:  # the user's class failing to build: say where and why
        raise ControllerDefinitionError(
            _raising_site(exc, cls) if _in_file_of(exc, cls) else definition_site(cls),
            f"{cls.__qualname__}() fails: {_one_line(exc)}",
            "every field needs a default (gains: field(default_factory=MyGains))",
        ) from exc
    _probe_law(cls, ctrl)
    if cls.constrain is not None:
        _probe_constraint(cls, ctrl)


def _in_file_of(exc: BaseException, obj: Any) -> bool:
    try:
        home = inspect.getsourcefile(obj)
    except TypeError:
        return False
    return any(f.filename == home for f in traceback.extract_tb(exc.__traceback__))


def _source_file(fn: Any) -> str | None:
    try:
        return inspect.getsourcefile(_py_func(fn))
    except TypeError:
        return None


def _real(path: str) -> str:
    return os.path.realpath(os.path.abspath(path))


_FILE_LINE = re.compile(r'File "([^"]+)", line (\d+)')


def compile_error(cls: Any, exc: BaseException) -> ControllerDefinitionError | None:
    """numba's typing error for the law of ``cls`` as a message of at most three lines
    naming the user's file, line and function; None if the error does not point into
    the file of the law (or its constraint hook).

    numba prints a page, in colour, naming its own templates
    (:mod:`quadblf.control.dispatch`); its first statement of the problem and the
    line of the user's file it points at are what the user needs.
    """
    text = _ANSI.sub("", str(exc))
    files = {_real(f) for f in (_source_file(cls.law), _source_file(cls.constrain)) if f}
    # numba writes the paths relative to the working folder
    hits = [(_real(p), int(n)) for p, n in _FILE_LINE.findall(text) if _real(p) in files]
    if not hits:
        return None
    path = hits[0][0]
    numbers = sorted({n for p, n in hits if p == path})  # numba's order varies
    skip = ("Failed in ", "During:", "File ", "<source", "Rewrite", "- argument", "\u2500")
    lines = [s.strip() for s in text.splitlines()]
    summary = next(
        (s for s in lines if s and not s.startswith(skip) and not s.startswith(("^", "def "))),
        "numba cannot compile it",
    )
    summary = summary if len(summary) <= 160 else summary[:157] + "..."
    fn = cls.law if _real(_source_file(cls.law) or "") == path else cls.constrain
    name = getattr(_py_func(fn), "__qualname__", "").split("__in_")[0]
    at = ", ".join(map(str, numbers))
    return ControllerDefinitionError(
        f"{_shown(path)}:{numbers[0]}: {name}",
        f"numba cannot compile it: {summary}",
        f"numba points at line{'s' if len(numbers) > 1 else ''} {at}; its own message is "
        "this error's __cause__",
    )


@contextmanager
def user_law_errors(*classes: Any) -> Iterator[None]:
    """Re-raise numba's typing error for the law of one of ``classes`` (compiled in the
    block) as :func:`compile_error`'s message; any other error passes unchanged."""
    from numba.core.errors import TypingError

    try:
        yield
    except TypingError as exc:
        for cls in classes:
            if cls.__module__ == "quadblf" or cls.__module__.startswith("quadblf."):
                continue
            err = compile_error(cls, exc)
            if err is not None:
                raise err from exc
        raise
