"""Adaptive backstepping (section 5): laws vs sympy, Lyapunov decrease, adaptation, projection."""

import functools
import math

import numpy as np
import pytest
import sympy as sp

from quadblf import _layout as L
from quadblf.control import Adaptive, AdaptiveGains, Backstepping, OuterLoopSettings
from quadblf.control.adaptive import MAMBO_LIMITS_GAINS, PARAMETER_NAMES, true_parameters
from quadblf.errors import ConfigError
from quadblf.model.parameters import MAMBO
from quadblf.references import AttitudeTrajectory, Circle, Lemniscate, PaperTrajectory
from quadblf.results.status import Status
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate

from .golden.measured import load as load_measured
from .golden.measured import rtol as measured_rtol
from .symbolic import adaptive_law

MEASURED = load_measured()  # measured anchors with their provenance: tests/golden/measured.py

k1, k2 = sp.symbols("k1 k2", positive=True)
r1, r2, g_s = sp.symbols("r1 r2 g_s", real=True)

# x2' = f0 + sum a_j phi_j + b w, written from the paper's eq. (4)
LAWS = {
    "two_regressors": adaptive_law(0, [r1, r2], k1, k2),  # roll, pitch
    "one_regressor": adaptive_law(0, [r1], k1, k2),  # yaw
    "drift_only": adaptive_law(g_s, [], k1, k2),  # z: f0 = g
    "none": adaptive_law(0, [], k1, k2),  # x, y
}

IDX = {n: i for i, n in enumerate(PARAMETER_NAMES)}


def ev(expr, syms, **vals):
    subs = {}
    for k, v in vals.items():
        if k in syms:
            subs[syms[k]] = v
        elif k in ("k1", "k2", "r1", "r2", "g_s"):
            subs[{"k1": k1, "k2": k2, "r1": r1, "r2": r2, "g_s": g_s}[k]] = v
    return float(expr.subs(subs))


def channel(law, x1, x2, yd, dyd, ddyd, kk1, kk2, regs, est_a, gam_a, bh, gb, w_applied):
    w_expr, upd, syms = LAWS[law]
    vals = dict(
        x1=x1,
        x2=x2,
        yd=yd,
        dyd=dyd,
        ddyd=ddyd,
        k1=kk1,
        k2=kk2,
        bh=bh,
        gb=gb,
        w_applied=w_applied,
        g_s=MAMBO.g,
    )
    for j, (rv, a, ga) in enumerate(zip(regs, est_a, gam_a, strict=True)):
        vals[f"r{j + 1}"] = rv
        vals[f"ah{j}"] = a
        vals[f"ga{j}"] = ga
    w = ev(w_expr, syms, **vals)
    rates = [ev(upd[f"a{j}"], syms, **vals) for j in range(len(regs))] + [
        ev(upd["b"], syms, **vals)
    ]
    return w, rates


def test_laws_and_updates_match_the_derivation():
    rng = np.random.default_rng(11)
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.4, omega=0.8, yaw=0.2, yaw_rate=0.05)
    checked = 0
    for _ in range(80):
        gains = AdaptiveGains(
            **{
                f"k{i}": float(rng.uniform(0.5, 80.0) if i <= 6 else rng.uniform(0.3, 4.0))
                for i in range(1, 13)
            }
        )
        nominal = MAMBO.with_errors(m=rng.uniform(-0.2, 0.2), Ix=rng.uniform(-0.2, 0.2))
        ctrl = Adaptive(
            gains=gains,
            gamma=float(rng.uniform(0.01, 5.0)),
            nominal=nominal,
            gammas={"b1": 0.7, "a3": 3.0},
            outer=OuterLoopSettings(max_tilt=1.5),
        )
        nom = ctrl.nominal_parameters(MAMBO)
        est0 = nom * rng.uniform(
            0.7, 1.4, nom.size
        )  # estimates away from nominal, inside the intervals
        x = np.zeros(12)
        x[[0, 2]] = rng.uniform(-0.3, 0.3, 2)
        x[4] = rng.uniform(-1, 1)
        x[[1, 3, 5]] = rng.uniform(-2, 2, 3)
        x[[6, 8, 10]] = rng.uniform(-0.3, 0.3, 3) + [1.0, 0.3, 0.0]
        x[[7, 9, 11]] = rng.uniform(-0.3, 0.3, 3)
        xc = np.concatenate([rng.uniform(-0.2, 0.2, 4), est0])
        t, wr = float(rng.uniform(0, 20)), float(rng.uniform(-500, 500))
        out = ctrl.evaluate(t, x, ref, xc=xc, omega_r=wr)
        d = out.diagnostics
        if d["tilt_limited"] or d["thrust_guard"]:
            continue
        checked += 1
        s = ref.evaluate(t)
        kk = gains.as_array()
        gam = ctrl.adaptation_gains(MAMBO)
        upd = out.state_derivative[4:]
        e = est0
        # roll: regressors th' psi', th' w_r; w = U2
        w, rates = channel(
            "two_regressors",
            x[0],
            x[1],
            d["phi_d"],
            d["phi_d_dot"],
            d["phi_d_ddot"],
            kk[0],
            kk[1],
            [x[3] * x[5], x[3] * wr],
            [e[0], e[1]],
            [gam[0], gam[1]],
            e[2],
            gam[2],
            out.u[1],
        )
        assert out.u[1] == pytest.approx(w, rel=1e-9)
        assert upd[[0, 1, 2]] == pytest.approx(rates, rel=1e-9, abs=1e-300)
        # pitch: phi' psi', phi' w_r; w = U3
        w, rates = channel(
            "two_regressors",
            x[2],
            x[3],
            d["theta_d"],
            d["theta_d_dot"],
            d["theta_d_ddot"],
            kk[2],
            kk[3],
            [x[1] * x[5], x[1] * wr],
            [e[3], e[4]],
            [gam[3], gam[4]],
            e[5],
            gam[5],
            out.u[2],
        )
        assert out.u[2] == pytest.approx(w, rel=1e-9)
        assert upd[[3, 4, 5]] == pytest.approx(rates, rel=1e-9, abs=1e-300)
        # yaw: th' phi'; w = U4
        w, rates = channel(
            "one_regressor",
            x[4],
            x[5],
            s.yaw[0],
            s.yaw_rate[0],
            s.yaw_acceleration[0],
            kk[4],
            kk[5],
            [x[3] * x[1]],
            [e[6]],
            [gam[6]],
            e[7],
            gam[7],
            out.u[3],
        )
        assert out.u[3] == pytest.approx(w, rel=1e-9)
        assert upd[[6, 7]] == pytest.approx(rates, rel=1e-9, abs=1e-300)
        # z: z'' = g + b_z w, w = -c(phi) c(theta) U1
        cc = math.cos(x[0]) * math.cos(x[2])
        w, rates = channel(
            "drift_only",
            x[6],
            x[7],
            s.position[0, 2],
            s.velocity[0, 2],
            s.acceleration[0, 2],
            kk[6],
            kk[7],
            [],
            [],
            [],
            e[8],
            gam[8],
            -cc * out.u[0],
        )
        assert -cc * out.u[0] == pytest.approx(w, rel=1e-9)
        assert upd[8] == pytest.approx(rates[0], rel=1e-9)
        # x, y: x'' = b_x w, w = U1 U_x (U_x from the commanded angles, eq. 45)
        pc, tc, psi_d = d["phi_c"], d["theta_c"], s.yaw[0]
        ux = math.cos(pc) * math.sin(tc) * math.cos(psi_d) + math.sin(pc) * math.sin(psi_d)
        uy = math.cos(pc) * math.sin(tc) * math.sin(psi_d) - math.sin(pc) * math.cos(psi_d)
        for axis, i, j, uu in (("x", 0, 8, ux), ("y", 1, 10, uy)):
            w, rates = channel(
                "none",
                x[8 + 2 * i],
                x[9 + 2 * i],
                s.position[0, i],
                s.velocity[0, i],
                s.acceleration[0, i],
                kk[j],
                kk[j + 1],
                [],
                [],
                [],
                e[9 + i],
                gam[9 + i],
                out.u[0] * uu,
            )
            assert out.u[0] * uu == pytest.approx(w, rel=1e-8), axis
            assert upd[9 + i] == pytest.approx(rates[0], rel=1e-8), axis
    assert checked >= 50


def test_gains_are_normalised_by_nominal_squared():
    c = Adaptive(gains="paper", gamma=0.1, gammas={"b_z": 0.5})
    g = c.adaptation_gains(MAMBO)
    nom = true_parameters(MAMBO)
    assert g[IDX["b1"]] == pytest.approx(0.1 * nom[IDX["b1"]] ** 2)
    assert g[IDX["b_z"]] == pytest.approx(0.5 / MAMBO.m**2)
    raw = Adaptive(gains="paper", gamma=0.1, normalize=False).adaptation_gains(MAMBO)
    assert np.all(raw == 0.1)


def test_roll_channel_composite_lyapunov_non_increasing():
    """Roll tracking an exact sinusoidal reference, with a 20 % inertia error:
    V = (e1^2 + e2^2)/2 + sum theta_tilde^2/(2 gamma) is non-increasing (to integration accuracy)."""
    true = MAMBO.with_errors(Ix=0.2, Iy=-0.2, Iz=0.2)
    ctrl = Adaptive(
        gains=MAMBO_LIMITS_GAINS,
        gamma=0.5,
        nominal=MAMBO,
        outer=OuterLoopSettings(attitude_source="reference"),
    )
    ref = AttitudeTrajectory(
        position=(0.0, 0.0, 0.0), roll_amplitude=0.2, roll_omega=2.0, pitch_amplitude=0.0
    )
    # from rest at the origin: the roll rate's initial error drives the adaptation
    settings = SimSettings(duration=20.0, dt=5e-4)
    r = simulate(ctrl, ref, vehicle=true, settings=settings, x0="origin")
    assert r.success
    V = ctrl.composite_lyapunov(r, true, channels=("roll",))
    est = r.controller_states[:, 4 + IDX["b1"]]
    assert abs(est[-1] - true.b1) < 0.8 * abs(est[0] - true.b1)  # it did adapt
    dV = np.diff(V)
    assert np.all(dV <= 1e-7 * V[0])
    assert V[-1] < V[0]


@pytest.fixture(scope="module")
def mismatch_runs():
    return mismatch_runs_()


@functools.lru_cache(maxsize=1)
def mismatch_runs_():
    true = MAMBO.with_errors(m=0.3, Ix=0.2, Iy=-0.2, Iz=0.2)
    settings = SimSettings(duration=30.0)
    ad = simulate(
        Adaptive(gains=MAMBO_LIMITS_GAINS, nominal=MAMBO),
        PaperTrajectory(),
        vehicle=true,
        settings=settings,
    )
    bs = simulate(Backstepping(nominal=MAMBO), PaperTrajectory(), vehicle=true, settings=settings)
    return true, ad, bs


def steady(r, axis):
    return float(np.max(np.abs(r.tracking_error(axis)[r.t >= 20.0])))


def test_adaptive_beats_classical_with_the_same_wrong_model(mismatch_runs):
    true, ad, bs = mismatch_runs
    assert ad.success and bs.success
    # classical backstepping keeps the altitude offset section 4.2's U1 implies with a 30 %
    # mass error: e7 = g (1 - m/m_hat) / (1 + k7 k8) (tests/test_data_checks.py derives it);
    # the transient of the 1 m start has decayed as exp(-1.4 t) by t = 20 s (1.4 1/s: the
    # slower z pole), to ~1e-12 m
    k7, k8 = 2.7, 1.4
    offset = MAMBO.g * (1.0 - true.m / MAMBO.m) / (1.0 + k7 * k8)
    assert np.max(np.abs(bs.tracking_error("z")[bs.t >= 20.0] - offset)) < 1e-9 * abs(offset)
    # ... the adaptive law removes it (to 7e-8 m, recorded) and is no worse on x, where
    # the error is the lag behind the moving x_d, not the model: the recorded steady errors
    assert steady(ad, "x") <= steady(bs, "x")
    for which, r, axis in (("ad", ad, "x"), ("bs", bs, "x"), ("ad", ad, "z")):
        name = f"mismatch_{which}_steady_{axis}"
        assert steady(r, axis) == pytest.approx(MEASURED[name], rel=measured_rtol(name)), name


def test_altitude_estimate_converges_to_the_true_inverse_mass(mismatch_runs):
    true, ad, _ = mismatch_runs
    bz = ad.controller_states[:, 4 + IDX["b_z"]]
    assert abs(bz[0] - true.b4) / true.b4 == pytest.approx(0.3, abs=1e-12)
    assert abs(bz[-1] - true.b4) / true.b4 < 1e-3


def test_persistently_exciting_references_drive_estimates_to_truth():
    true = MAMBO.with_errors(m=0.3, Ix=0.2, Iy=-0.2, Iz=0.2)
    # a figure-eight started on the reference excites the x and y channels
    ref = Lemniscate(a=1.0, omega=0.8)
    s = ref.evaluate(0.0)
    x0 = np.zeros(12)
    x0[[8, 10, 6]] = s.position[0]
    x0[[9, 11, 7]] = s.velocity[0]
    r = simulate(
        Adaptive(gains=MAMBO_LIMITS_GAINS, gamma=0.2, nominal=MAMBO),
        ref,
        vehicle=true,
        x0=x0,
        settings=SimSettings(duration=60.0),
    )
    assert r.success
    err = np.abs(r.controller_states[:, 4:] / true_parameters(true) - 1.0)
    for name in ("b_x", "b_y", "b_z"):
        assert err[-1, IDX[name]] < err[0, IDX[name]] / 3.0, name
    # a roll sinusoid excites 1/Ix
    ra = simulate(
        Adaptive(
            gains=MAMBO_LIMITS_GAINS,
            gamma=0.5,
            nominal=MAMBO,
            outer=OuterLoopSettings(attitude_source="reference"),
        ),
        AttitudeTrajectory(),
        vehicle=true,
        settings=SimSettings(duration=40.0),
        x0="origin",  # from rest: the start's errors excite it too
    )
    erra = np.abs(ra.controller_states[:, 4:] / true_parameters(true) - 1.0)
    assert erra[-1, IDX["b1"]] < erra[0, IDX["b1"]] / 2.0


def test_projection_keeps_b_estimates_in_their_interval():
    # initial estimate at the bottom of its interval, with the true value far above:
    # a wrong-signed initial error; fast adaptation pushes hard against the bounds
    true = MAMBO.with_errors(m=-0.5)
    ctrl = Adaptive(
        gains=MAMBO_LIMITS_GAINS,
        gamma=50.0,
        nominal=MAMBO,
        initial={"b_z": 0.26, "b1": 3.9},
        b_interval=(0.25, 4.0),
    )
    r = simulate(ctrl, PaperTrajectory(), vehicle=true, settings=SimSettings(duration=10.0))
    lo, hi = ctrl.bounds(MAMBO)
    est = r.controller_states[:, 4:]
    for name in ("b1", "b2", "b3", "b_z", "b_x", "b_y"):
        j = IDX[name]
        assert np.all(est[:, j] >= lo[j]) and np.all(est[:, j] <= hi[j]), name
    assert r.t.size > 100


def test_estimates_are_result_columns(tmp_path):
    r = simulate(Adaptive(gains=MAMBO_LIMITS_GAINS), settings=SimSettings(duration=1.0))
    df = r.to_dataframe()
    for n in PARAMETER_NAMES:
        assert f"{n}_hat" in df.columns
    assert df["b1_hat"].iloc[0] == pytest.approx(MAMBO.b1)


def test_paper_gains_fail_in_the_cascade():
    """The paper's adaptive gains (position loop k9 = 291 faster than the attitude loop) do not
    survive the cascaded simulation: documented in docs/adaptive.md."""
    from quadblf.model.dynamics import PlantSettings

    free = simulate(Adaptive(gains="paper"), PaperTrajectory())
    # without rotor limits the run "completes" but the drone flies off at the tilt-command limit
    assert free.success
    assert np.max(np.abs(free.tracking_error("x"))) > 10.0
    assert np.mean(free.diagnostics["tilt_limited"][free.t > 4.0]) > 0.9
    limited = simulate(
        Adaptive(gains="paper"), PaperTrajectory(), plant=PlantSettings(rotor_saturation=True)
    )
    assert limited.status is Status.TILT_LIMIT
    assert 3.0 < limited.t_end < 6.0
    # the documented alternative gains fly the same scenario inside the Mambo's limits
    ok = simulate(
        Adaptive(gains=MAMBO_LIMITS_GAINS),
        PaperTrajectory(),
        plant=PlantSettings(rotor_saturation=True),
    )
    assert ok.success and np.max(ok.u[:, 0]) < MAMBO.max_thrust
    assert np.max(np.abs(ok.tracking_error("x"))[ok.t > 10.0]) < 0.01


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"gamma": 0.0}, "controller.gamma"),
        ({"gamma": -1.0}, "controller.gamma"),
        ({"gammas": {"b1": 0.0}}, "controller.gammas.b1"),
        ({"gammas": {"mass": 1.0}}, "controller.gammas.mass"),
        ({"b_interval": (2.0, 1.0)}, "controller.b_interval"),
        ({"b_interval": (1.0, 1.0)}, "controller.b_interval"),
        ({"b_interval": (0.0, 2.0)}, "controller.b_interval"),
        ({"b_interval": (0.5,)}, "controller.b_interval"),
        ({"initial": {"b_z": 10.0}}, "controller.initial.b_z"),
        ({"boundary_layer": 0.0}, "controller.boundary_layer"),
        ({"normalize": "yes"}, "controller.normalize"),
    ],
)
def test_bad_settings(kwargs, field):
    with pytest.raises(ConfigError) as info:
        Adaptive(gains="paper", **kwargs)
    assert info.value.field == field


def test_layout_fits():
    c = Adaptive(gains="paper")
    C = c.pack(MAMBO)
    assert C.size == L.NC and c.n_states == 4 + len(PARAMETER_NAMES) <= L.NXC_MAX
