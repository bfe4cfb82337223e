"""BLF backstepping (section 6): laws vs sympy, alpha', barriers, Proposition 1, evaluator."""

import math

import numpy as np
import pytest
import sympy as sp

from quadblf.control import BLF, Backstepping, OuterLoopSettings
from quadblf.control.blf import BLFGains, blf_channel
from quadblf.errors import ConfigError
from quadblf.model.constraints import (
    PAPER_CONSTRAINTS,
    Constraints,
    constraint_violations,
    prop1_bound,
)
from quadblf.model.dynamics import PlantSettings
from quadblf.model.parameters import MAMBO
from quadblf.references import AttitudeTrajectory, Circle, Hover, PaperTrajectory
from quadblf.results.status import Status
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate

from .golden.measured import load as load_measured
from .golden.measured import rtol as measured_rtol
from .symbolic import blf_law

MEASURED = load_measured()  # measured anchors with their provenance: tests/golden/measured.py

k1, k2 = sp.symbols("k1 k2", positive=True)
fx, gx = sp.symbols("fx gx", real=True)
U_EXPR, ALPHA, ALPHA_DOT, SYMS = blf_law(fx, gx, k1, k2)


_ARGS = [SYMS[k] for k in ("x1", "x2", "yd", "dyd", "ddyd", "kb")] + [k1, k2, fx, gx]
_U = sp.lambdify(_ARGS, U_EXPR, "math")


def sym_u(F, G, **v):
    return float(
        _U(*(v[k] for k in ("x1", "x2", "yd", "dyd", "ddyd", "kb")), v["k1"], v["k2"], F, G)
    )


def test_laws_match_the_derivation():
    rng = np.random.default_rng(5)
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.4, omega=0.8, yaw=0.2, yaw_rate=0.05)
    checked = 0
    for _ in range(120):
        # attitude and z gains like the paper's; x/y gains small enough to stay below the tilt limit
        gains = BLFGains(
            **{
                f"k{i}": float(rng.uniform(0.05, 5.0) if i % 2 else rng.uniform(1.0, 20.0))
                for i in range(1, 9)
            },
            **{
                f"k{i}": float(rng.uniform(0.002, 0.02) if i % 2 else rng.uniform(0.3, 2.0))
                for i in range(9, 13)
            },
        )
        # asymmetric bounds on some axes
        cons = Constraints(
            phi=(-0.5, 0.7), theta=0.6, psi=(-2.0, 3.0), z=(-2.0, 1.5), x=3.0, y=(-2.5, 4.0)
        )
        ctrl = BLF(gains=gains, constraints=cons, outer=OuterLoopSettings(max_tilt=1.5))
        x = np.zeros(12)
        x[[0, 2]] = rng.uniform(-0.3, 0.3, 2)
        x[4] = rng.uniform(-0.5, 0.5)
        x[[1, 3, 5]] = rng.uniform(-2, 2, 3)
        x[[6, 8, 10]] = rng.uniform(-0.5, 0.5, 3) + [1.0, 0.3, 0.0]
        x[[7, 9, 11]] = rng.uniform(-0.3, 0.3, 3)
        xc = np.array(
            [rng.uniform(-0.2, 0.2), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1)]
        )
        t, wr = float(rng.uniform(0, 20)), float(rng.uniform(-500, 500))
        out = ctrl.evaluate(t, x, ref, xc=xc, omega_r=wr)
        d = out.diagnostics
        assert out.code == 0
        if d["tilt_limited"] or d["thrust_guard"]:
            continue
        checked += 1
        s = ref.evaluate(t)
        kk = gains.as_array()
        b = cons.bounds()

        def kb(axis_index, e, b=b):
            return b[axis_index, 1] if e >= 0 else -b[axis_index, 0]

        ix, iy, iz, jr = MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.Jr
        # roll: F = a1 th' psi' + a3 th' w_r, G = 1/Ix  (eq. 4)
        F = (iy - iz) / ix * x[3] * x[5] - jr / ix * x[3] * wr
        u2 = sym_u(
            F,
            1 / ix,
            x1=x[0],
            x2=x[1],
            yd=d["phi_d"],
            dyd=d["phi_d_dot"],
            ddyd=d["phi_d_ddot"],
            kb=kb(0, x[0] - d["phi_d"]),
            k1=kk[0],
            k2=kk[1],
        )
        F = (iz - ix) / iy * x[1] * x[5] + jr / iy * x[1] * wr
        u3 = sym_u(
            F,
            1 / iy,
            x1=x[2],
            x2=x[3],
            yd=d["theta_d"],
            dyd=d["theta_d_dot"],
            ddyd=d["theta_d_ddot"],
            kb=kb(1, x[2] - d["theta_d"]),
            k1=kk[2],
            k2=kk[3],
        )
        F = (ix - iy) / iz * x[3] * x[1]
        u4 = sym_u(
            F,
            1 / iz,
            x1=x[4],
            x2=x[5],
            yd=s.yaw[0],
            dyd=s.yaw_rate[0],
            ddyd=s.yaw_acceleration[0],
            kb=kb(2, x[4] - s.yaw[0]),
            k1=kk[4],
            k2=kk[5],
        )
        cc = math.cos(x[0]) * math.cos(x[2])
        u1 = sym_u(
            MAMBO.g,
            -cc / MAMBO.m,
            x1=x[6],
            x2=x[7],
            yd=s.position[0, 2],
            dyd=s.velocity[0, 2],
            ddyd=s.acceleration[0, 2],
            kb=kb(3, x[6] - s.position[0, 2]),
            k1=kk[6],
            k2=kk[7],
        )
        assert out.u == pytest.approx([u1, u2, u3, u4], rel=1e-8)
        pc, tc, psi_d = d["phi_c"], d["theta_c"], s.yaw[0]
        ux_impl = math.cos(pc) * math.sin(tc) * math.cos(psi_d) + math.sin(pc) * math.sin(psi_d)
        uy_impl = math.cos(pc) * math.sin(tc) * math.sin(psi_d) - math.sin(pc) * math.cos(psi_d)
        ux = sym_u(
            0.0,
            out.u[0] / MAMBO.m,
            x1=x[8],
            x2=x[9],
            yd=s.position[0, 0],
            dyd=s.velocity[0, 0],
            ddyd=s.acceleration[0, 0],
            kb=kb(4, x[8] - s.position[0, 0]),
            k1=kk[8],
            k2=kk[9],
        )
        uy = sym_u(
            0.0,
            out.u[0] / MAMBO.m,
            x1=x[10],
            x2=x[11],
            yd=s.position[0, 1],
            dyd=s.velocity[0, 1],
            ddyd=s.acceleration[0, 1],
            kb=kb(5, x[10] - s.position[0, 1]),
            k1=kk[10],
            k2=kk[11],
        )
        assert (ux_impl, uy_impl) == pytest.approx((ux, uy), rel=1e-8, abs=1e-12)
    assert checked >= 60


def test_alpha_dot_matches_finite_difference_of_alpha():
    # a smooth trajectory of the channel and of its reference
    def traj(t):
        return 0.2 * math.sin(1.3 * t) + 0.05, 0.26 * math.cos(1.3 * t)

    def ref(t):
        return 0.1 * math.sin(2.0 * t), 0.2 * math.cos(2.0 * t), -0.4 * math.sin(2.0 * t)

    for t in np.linspace(0.1, 6.0, 40):
        for lo, hi in ((-0.5, 0.5), (-0.4, 0.9)):

            def alpha(tt, lo=lo, hi=hi):
                x1, x2 = traj(tt)
                yd, dyd, ddyd = ref(tt)
                return blf_channel(x1, x2, yd, dyd, ddyd, lo, hi, 1.7, 4.0)[5]

            x1, x2 = traj(t)
            yd, dyd, ddyd = ref(t)
            e = x1 - yd
            h = 1e-6
            if abs(e) < 1e-3:  # alpha' jumps at e = 0 for asymmetric bounds
                continue
            fd = (alpha(t + h) - alpha(t - h)) / (2 * h)
            assert blf_channel(x1, x2, yd, dyd, ddyd, lo, hi, 1.7, 4.0)[6] == pytest.approx(
                fd, rel=1e-6, abs=1e-8
            )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_attitude_subsystem_stays_inside_prop1_bound(seed):
    rng = np.random.default_rng(seed)
    ref = AttitudeTrajectory(
        position=(0.0, 0.0, 1.0),
        roll_amplitude=0.15,
        roll_omega=1.0,
        pitch_amplitude=0.1,
        pitch_omega=1.5,
    )
    ctrl = BLF(gains="paper", outer=OuterLoopSettings(attitude_source="reference"))
    eps = PAPER_CONSTRAINTS.bounds()[:, 1]
    x0 = np.zeros(12)
    x0[6] = 1.0
    x0[[0, 2, 4]] = rng.uniform(-0.9, 0.9, 3) * eps[:3]
    x0[[1, 3, 5]] = rng.uniform(-0.3, 0.3, 3)
    r = simulate(ctrl, ref, x0=x0, settings=SimSettings(duration=15.0))
    assert r.status is Status.COMPLETED
    p = prop1_bound(r)
    for axis in ("phi", "theta", "psi", "z"):
        assert p[axis]["holds"], (axis, p[axis])
    assert np.all(r.diagnostics["margin_phi"] > 0)


@pytest.mark.parametrize("z0", [-1.5, 0.3, 3.5])
def test_altitude_subsystem_stays_inside_prop1_bound(z0):
    x0 = np.zeros(12)
    x0[6] = z0  # z_d = 1: |e(0)| < 3
    x0[7] = 0.5
    r = simulate(
        BLF(gains="paper"),
        Hover(position=(0.0, 0.0, 1.0)),
        x0=x0,
        settings=SimSettings(duration=15.0),
    )
    assert r.status is Status.COMPLETED
    assert np.all(r.state("phi") == 0.0) and np.all(r.state("x") == 0.0)  # level attitude
    p = prop1_bound(r)
    assert p["z"]["holds"]
    e = r.state("z") - 1.0
    assert np.max(np.abs(e)) <= 3.0 * p["factor"]
    # and the tracking error converges
    assert abs(e[-1]) < 1e-3


def test_asymmetric_barrier_keeps_error_in_asymmetric_interval():
    # start 1 m below the reference (z down: e = +1), climbing fast; forbid overshoot above it
    # beyond 5 cm
    x0 = np.zeros(12)
    x0[6], x0[7] = 2.0, -3.0
    gains = BLFGains(k7=0.5, k8=1.0)  # a lightly damped z loop
    hover = Hover(position=(0.0, 0.0, 1.0))
    sym = simulate(
        BLF(gains=gains, constraints=Constraints(z=1.5)),
        hover,
        x0=x0,
        settings=SimSettings(duration=20.0),
    )
    e_sym = sym.state("z") - 1.0
    assert np.min(e_sym) < -0.05  # the symmetric barrier lets it overshoot
    asym = simulate(
        BLF(gains=gains, constraints=Constraints(z=(-0.05, 1.5))),
        hover,
        x0=x0,
        settings=SimSettings(duration=20.0),
    )
    assert asym.success
    e = asym.state("z") - 1.0
    assert np.min(e) > -0.05 and np.max(e) < 1.5
    v = constraint_violations(asym, Constraints(z=(-0.05, 1.5)))
    assert v["z"]["count"] == 0 and v["z"]["peak_ratio"] < 1.0


def test_evaluator_finds_the_violations_of_backstepping_with_tight_bounds():
    r = simulate(Backstepping(), PaperTrajectory(), settings=SimSettings(duration=10.0))
    tight = Constraints(x=0.1, y=0.5, z=3.0)
    v = constraint_violations(r, tight)
    # the reference jumps at t = 3 s by 0.148 m in x and 0.648 m in y
    for axis in ("x", "y"):
        assert v[axis]["count"] == 1
        assert v[axis]["first_time"] == pytest.approx(3.0, abs=2e-3)
        assert v[axis]["time_outside"] > 0
        assert v[axis]["peak_ratio"] >= 1.0 and v[axis]["min_margin"] <= 0.0
    assert 0.1478 / 0.1 <= v["x"]["peak_ratio"] < 1.7  # the jump, then a short lag behind x_d
    assert v["z"]["count"] == 0 and v["z"]["peak_ratio"] == pytest.approx(1 / 3, rel=1e-6)
    assert v["phi"]["count"] == 0


def test_barrier_left_status_under_rotor_saturation():
    r = simulate(BLF(gains="paper"), PaperTrajectory(), plant=PlantSettings(rotor_saturation=True))
    assert r.status is Status.BARRIER_LEFT
    assert r.event["quantity"] in ("phi", "theta")
    # the same event as run 6 of tests/test_batch.py (4 s of the same scenario): its time is
    # recorded, with its provenance and tolerance, in tests/golden/measured.json
    name = "batch_blf_saturated_barrier_time"
    assert r.event["time"] == pytest.approx(MEASURED[name], rel=measured_rtol(name))
    eps = math.pi / 10
    assert abs(r.event["value"]) >= eps
    # the recorded samples end before the barrier, never NaN
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
    assert np.all(r.diagnostics["margin_theta"] > 0) and np.all(r.diagnostics["margin_phi"] > 0)


def test_paper_run_inside_all_barriers_without_saturation():
    r = simulate(BLF(gains="paper"), PaperTrajectory())
    assert r.success
    v = constraint_violations(r)
    assert all(v[a]["count"] == 0 for a in v)
    # docs/blf.md: the printed gains ask for a negative heave force right away. At t = 0
    # (level, at rest, z = 0, z_d = 1: e7 = -1, eps = 3, k7 = 1, k8 = 10) eq. (38) gives
    # alpha8 = -k7 (eps^2 - e7^2) e7 = 8, e8 = 0 - 8, alpha8' = 0, and eq. (43) with g:
    # U1 = m [g + k8 e8 - alpha8' + e7 / (eps^2 - e7^2)] = m (g - 80 - 1/8)
    u1_0 = MAMBO.m * (MAMBO.g + 10.0 * (-8.0) - 0.0 + (-1.0) / (9.0 - 1.0))
    assert r.u[0, 0] == pytest.approx(u1_0, rel=1e-12) and u1_0 < -4.0
    assert np.max(r.u[:, 0]) > MAMBO.m * MAMBO.g  # and more than the weight later
    for name in ("V1", "V2", "margin_x", "margin_z"):
        assert name in r.diagnostics


def test_start_outside_a_barrier_is_refused():
    x0 = np.zeros(12)
    x0[6] = 5.0  # z error 4 m > eps = 3
    with pytest.raises(ConfigError, match="x0.z"):
        simulate(BLF(gains="paper"), Hover(position=(0.0, 0.0, 1.0)), x0=x0)
    x0 = np.zeros(12)
    x0[0] = 0.4  # roll error > pi/10
    with pytest.raises(ConfigError, match="x0.phi"):
        simulate(BLF(gains="paper"), Hover(position=(0.0, 0.0, 0.0)), x0=x0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"phi": 0.0}, "constraints.phi"),
        ({"x": -1.0}, "constraints.x"),
        ({"z": (1.0, -1.0)}, "constraints.z"),
        ({"z": (0.5, 1.0)}, "constraints.z"),
        ({"y": (-1.0, -1.0)}, "constraints.y"),
        ({"psi": (1.0,)}, "constraints.psi"),
        ({"theta": float("nan")}, "constraints.theta"),
    ],
)
def test_bad_constraints(kwargs, field):
    with pytest.raises(ConfigError) as info:
        Constraints(**kwargs)
    assert info.value.field == field


def test_constraints_round_trip_and_unknown_axis():
    c = Constraints(phi=0.2, x=(-1.0, 2.0))
    assert Constraints.from_dict(c.to_dict()) == c
    assert c.is_symmetric("phi") and not c.is_symmetric("x")
    with pytest.raises(ConfigError, match="constraints.roll"):
        Constraints.from_dict({"roll": 0.1})
