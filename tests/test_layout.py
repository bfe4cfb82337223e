"""The public slot names (quadblf.layout) name the slots the simulator really uses.

Each check compares with something defined independently of the layout modules:
the paper's state order written out here, the vehicle's own fields, a run's
recorded reference against the reference object's own evaluation, and the
custom-controller example's source.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from quadblf import MAMBO, Backstepping, SimSettings, simulate
from quadblf.control import registry
from quadblf.layout import command, controller, diagnostics, nominal, reference, state
from quadblf.references import Circle

ROOT = Path(__file__).resolve().parents[1]


def test_state_is_the_paper_order_of_eq_4():
    # eq. (4): x = [phi, phi', theta, theta', psi, psi', z, z', x, x', y, y']
    paper = ["phi", "phi'", "theta", "theta'", "psi", "psi'", "z", "z'", "x", "x'", "y", "y'"]
    assert [n.replace("_dot", "'") for n in state.NAMES] == paper
    assert [getattr(state, n) for n in state.NAMES] == list(range(12))


def test_nominal_slots_hold_the_vehicle_the_law_was_given():
    heavy = MAMBO.with_errors(m=0.5, Iz=-0.25)
    for name in registry.names():
        C = registry.make(name).pack(heavy)
        for field in nominal.NAMES:
            assert C[getattr(nominal, field)] == getattr(heavy, field), (name, field)
    assert controller.EXTRA >= nominal.FIRST + nominal.N and controller.N > controller.EXTRA


def test_reference_slots_hold_the_circles_closed_form():
    c = Circle(center=(0.2, -0.1, 1.0), radius=0.5, omega=0.7, phase=0.3, yaw=0.1, yaw_rate=0.05)
    r = simulate(Backstepping(), c, settings=SimSettings(duration=0.05))
    t = r.t[-1]
    a = c.omega * t + c.phase
    w = c.omega
    # x = cx + R cos(a), y = cy + R sin(a): derivatives k = 0..4 in closed form
    xs = [0.2 + 0.5 * np.cos(a), -0.5 * w * np.sin(a), -0.5 * w**2 * np.cos(a),
          0.5 * w**3 * np.sin(a), 0.5 * w**4 * np.cos(a)]  # fmt: skip
    ys = [-0.1 + 0.5 * np.sin(a), 0.5 * w * np.cos(a), -0.5 * w**2 * np.sin(a),
          -0.5 * w**3 * np.cos(a), 0.5 * w**4 * np.sin(a)]  # fmt: skip
    zs = [1.0, 0.0, 0.0, 0.0, 0.0]
    for axis, want in (("x", xs), ("y", ys), ("z", zs)):
        for k, suffix in enumerate(("", "_dot", "_ddot", "_dddot", "_ddddot")):
            got = r.reference[-1, getattr(reference, axis + suffix)]
            assert got == pytest.approx(want[k], abs=1e-12), axis + suffix
    assert r.reference[-1, reference.psi] == pytest.approx(0.1 + 0.05 * t, abs=1e-12)
    assert r.reference[-1, reference.psi_dot] == pytest.approx(0.05, abs=1e-12)
    assert r.reference[-1, reference.psi_ddot] == 0.0


def test_commands_and_diagnostics_land_where_results_read_them():
    r = simulate(Backstepping(), settings=SimSettings(duration=0.05))
    # U1 is the heave force: near hover it carries the weight (z down: U1 > 0)
    assert r.u[0, command.U1] == pytest.approx(MAMBO.m * MAMBO.g, rel=0.5)
    assert command.NAMES == ("U1", "U2", "U3", "U4")
    names = set(Backstepping().diagnostic_names())
    assert names <= set(diagnostics.NAMES) and "phi_d" in names
    assert diagnostics.NAMES.index("phi_d") == diagnostics.phi_d


def _imported_names(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out += [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
    return out


def test_the_custom_controller_example_uses_only_public_names():
    names = _imported_names(ROOT / "examples" / "custom_controller.py")
    quadblf_names = [n for n in names if n.split(".")[0] == "quadblf"]
    private = [n for n in quadblf_names if any(p.startswith("_") for p in n.split("."))]
    assert "quadblf.layout.state" in names and not private, private
    # and the law indexes with names, not numbers
    src = (ROOT / "examples" / "custom_controller.py").read_text()
    law = src[src.index("def pd_hover_eval") : src.index("@dataclass")]
    subscripts = [
        n
        for n in ast.walk(ast.parse(law))
        if isinstance(n, ast.Subscript) and isinstance(n.slice, ast.Constant)
    ]
    assert not subscripts, [ast.unparse(n) for n in subscripts]


def test_slot_names_are_unique_and_cover_their_vector():
    for mod in (state, reference, command, diagnostics):
        values = [getattr(mod, n) for n in mod.NAMES]
        assert values == list(range(mod.N)) and len(set(mod.NAMES)) == mod.N
    assert len({getattr(nominal, n) for n in nominal.NAMES}) == nominal.N
    assert np.array_equal(
        [getattr(nominal, n) for n in nominal.NAMES], nominal.FIRST + np.arange(nominal.N)
    )
