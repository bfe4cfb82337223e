"""Registering a controller checks it: a user's mistake is refused when the file is
imported (or named with ``--plugin``), in at most three lines naming the user's file
and function, exit status 2 on the command line; a plugin file compiles once."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from quadblf import SimSettings, simulate
from quadblf._compile import cache
from quadblf.cli import main
from quadblf.control import registry
from quadblf.control.checks import check_definition
from quadblf.errors import ConfigError, ControllerDefinitionError
from quadblf.plugins import load_plugin
from quadblf.references import Hover

ROOT = Path(__file__).resolve().parents[1]

GOOD = """
from dataclasses import dataclass, field

from quadblf.control import Controller, Gains, law, register
from quadblf.layout import command, controller, nominal, state


@law
def NAME_law(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag):
    k = C[controller.EXTRA]
    u_out[command.U1] = C[nominal.m] * C[nominal.g]
    u_out[command.U2] = -k * x[state.phi]
    u_out[command.U3] = -k * x[state.theta]
    u_out[command.U4] = -k * x[state.psi]
    return controller.OK, -1, 0.0


@dataclass(frozen=True)
class NAMEGains(Gains):
    k: float = 1.0


@register
@dataclass(frozen=True, kw_only=True)
class NAMEController(Controller):
    name = "NAME"
    law = staticmethod(NAME_law)
    uses_command_filter = False
    gains: NAMEGains = field(default_factory=NAMEGains)

    def _pack_extra(self, C, vehicle):
        C[controller.EXTRA] = self.gains.k
"""

PACK = """
    def _pack_extra(self, C, vehicle):
        C[controller.EXTRA] = self.gains.k
"""
RETURN = "    return controller.OK, -1, 0.0\n"
U4 = "    u_out[command.U4] = -k * x[state.psi]\n"

MISTAKES = {
    # (what the user wrote instead, the name the message must give)
    "missing_method": ((PACK, "\n"), "Controller"),
    "return_shape": ((RETURN, "    return controller.OK, -1\n"), "_law"),
    "write_past_end": ((U4, U4 + "    u_out[command.U4 + 1] = 0.0\n"), "_law"),
}


def _plugin(tmp_path, name: str, edit: tuple[str, str] | None = None):
    text = GOOD.replace("NAME", name)
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1])
    path = tmp_path / f"{name}_plugin.py"
    path.write_text(text)
    return path


def _line_of(path, text: str) -> int:
    """The line number of ``text`` in the file ``path``."""
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if text in ln)


def _assert_short_and_named(message: str, path, function: str) -> None:
    lines = message.splitlines()
    assert 1 <= len(lines) <= 3, message
    assert path.name in lines[0], message
    assert function in lines[0], message
    assert "\x1b[" not in message and "Traceback" not in message, message


@pytest.mark.parametrize("mistake", MISTAKES)
def test_a_mistake_is_refused_in_three_lines_naming_the_file(mistake, tmp_path, capsys):
    name = f"user_{mistake}"
    edit, function = MISTAKES[mistake]
    path = _plugin(tmp_path, name, edit)
    # Python: loading the file as a plugin, and importing it as a module of one's own
    with pytest.raises(ControllerDefinitionError) as info:
        load_plugin(str(path))
    _assert_short_and_named(str(info.value), path, f"{name}{function}")
    assert isinstance(info.value, ValueError) and isinstance(info.value, ConfigError)
    spec = importlib.util.spec_from_file_location(f"mine_{mistake}", path)
    with pytest.raises(ControllerDefinitionError) as again:
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
    assert str(again.value) == str(info.value)
    assert name not in registry.names()
    # the CLI: exit status 2, the message alone
    capsys.readouterr()
    out = tmp_path / "out"
    rc = main(["--plugin", str(path), "simulate", "--controller", name, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    _assert_short_and_named(err.removeprefix("quadblf: error: "), path, f"{name}{function}")
    assert not out.exists()


def test_the_messages_say_what_is_wrong(tmp_path):
    said, paths = {}, {}
    for mistake, (edit, _) in MISTAKES.items():
        paths[mistake] = _plugin(tmp_path, f"what_{mistake}", edit)
        with pytest.raises(ControllerDefinitionError) as info:
            load_plugin(str(paths[mistake]))
        said[mistake] = str(info.value)
    assert "does not define _pack_extra()" in said["missing_method"]
    assert "returns (0, -1)" in said["return_shape"]
    assert "not (code, axis, value)" in said["return_shape"]
    # the line of the write, and the array's length
    line = _line_of(paths["write_past_end"], "u_out[command.U4 + 1]")
    want = f"_plugin.py:{line}: what_write_past_end_law: writes u_out[4], past its end"
    assert want in said["write_past_end"], said["write_past_end"]
    assert "u_out holds 4 entries" in said["write_past_end"]


def test_a_write_past_the_end_from_a_compiled_helper_is_caught(tmp_path):
    """numba checks no bounds: a helper the law calls that writes u_out[4] changes the entry
    past the probe's array, which is checked."""
    helper = """
@law
def fill(u_out, v):
    for i in range(5):
        u_out[i] = v

"""
    path = _plugin(tmp_path, "user_helper")
    text = path.read_text().replace(
        "\n\n@law\ndef user_helper_law", helper + "\n@law\ndef user_helper_law"
    )
    text = text.replace(RETURN, "    fill(u_out, 1.0)\n" + RETURN)
    path.write_text(text)
    with pytest.raises(ControllerDefinitionError, match=r"writes u_out\[4\], past its end") as info:
        load_plugin(str(path))
    _assert_short_and_named(str(info.value), path, "user_helper_law")


def test_a_wrong_signature_and_a_law_not_compiled_are_refused(tmp_path):
    few = _plugin(
        tmp_path,
        "user_args",
        ("(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag)", "(C, t, x)"),
    )
    with pytest.raises(ControllerDefinitionError, match="takes 3 arguments; a law takes 11"):
        load_plugin(str(few))
    plain = _plugin(tmp_path, "user_plain", ("@law\ndef", "def"))
    with pytest.raises(ControllerDefinitionError, match="not compiled") as info:
        load_plugin(str(plain))
    _assert_short_and_named(str(info.value), plain, "user_plain_law")


@pytest.mark.parametrize("name", [n for n in registry.names() if registry.get(n).kind < 1000])
def test_every_built_in_controller_passes_the_checks(name):
    """The checks refuse no correct law: the package's own pass them (they are not run on
    them at import, where the probe would compile their helpers)."""
    check_definition(registry.get(name))


@pytest.mark.slow
def test_a_compile_error_names_the_users_line(tmp_path):
    """A branch the probe does not reach returns two values: numba cannot type the law.
    The error names the user's file and line in three lines at most, numba's as its cause."""
    late = "    if t > 1e6:\n        return controller.OK, -1\n"
    path = _plugin(tmp_path, "user_typing", (RETURN, late + RETURN))
    module = load_plugin(str(path))
    with pytest.raises(ControllerDefinitionError) as info:
        simulate(module.user_typingController(), Hover(), settings=SimSettings(duration=0.01))
    _assert_short_and_named(str(info.value), path, "user_typing_law")
    assert "numba cannot compile it: Can't unify return type" in str(info.value)
    line = _line_of(path, "return controller.OK, -1")  # the first: the stray one
    assert f"{path.name}:{line}:" in str(info.value)  # the line of the stray return first
    assert f"numba points at lines {line}, {line + 1}" in str(info.value)  # and the other
    from numba.core.errors import TypingError

    assert isinstance(info.value.__cause__, TypingError)
    registry.unregister("user_typing")


@pytest.mark.slow
def test_a_plugin_imported_and_then_named_with_plugin_compiles_once(tmp_path, capsys):
    path = _plugin(tmp_path, "user_once")
    spec = importlib.util.spec_from_file_location("user_once_module", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["user_once_module"] = module
    try:
        spec.loader.exec_module(module)  # the user's own import
        ran = simulate(module.user_onceController(), Hover(), settings=SimSettings(duration=0.2))
        assert ran.status.value == "completed"
        assert load_plugin(str(path)) is module  # the same module: no second copy of the file
        assert load_plugin(str(path)) is module  # loading twice neither
        out = tmp_path / "o"
        argv = ["--plugin", str(path), "simulate", "--controller", "user_once"]
        assert main([*argv, "--duration", "0.2", "--out", str(out)]) == 0
        assert json.loads((out / "metrics.json").read_text())["status"] == "completed"
        assert registry.get("user_once") is module.user_onceController
        # one set of compiled copies for the controller, one compiled law
        dispatch = [k for k in cache._COPIES if k[:2] == ("quadblf.control.dispatch", "user_once")]
        assert len(dispatch) == 1, dispatch
        assert len(module.user_once_law.signatures) == 1
    finally:
        registry.unregister("user_once")
        sys.modules.pop("user_once_module", None)


def test_the_example_passes_the_checks():
    """The custom-controller example (which imports nothing private: tests/test_layout.py)
    is registered and passes the checks again, called directly."""
    module = load_plugin(str(ROOT / "examples" / "custom_controller.py"))
    check_definition(module.PDHover)
