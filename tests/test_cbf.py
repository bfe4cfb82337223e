"""The CBF safety filter (quadblf.control.cbf) against computations written here.

The barrier rows are rebuilt by hand (z) and by sympy from eq. (2) (x, degree 4),
the QP's solution with one active row against its closed form, the error
derivatives against finite differences of trajectories of ``paper_rhs``; the
rotor limits, the slack's reporting, the fallback and the settings' checks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from quadblf.control.cbf import CBFFilter, CBFGains, CBFSettings, error_jets
from quadblf.control.host import HostContext, HostInput, HostPolicy
from quadblf.errors import ConfigError
from quadblf.model.constraints import Constraints
from quadblf.model.dynamics import PlantSettings, pack_plant, paper_rhs
from quadblf.model.parameters import MAMBO
from quadblf.references import Hover

V = MAMBO
HOVER = V.m * V.g
SPAN = V.omega_max**2 - V.omega_min**2
# the scales of the filter's weight, written from the rotor limits here
SCALE = np.array([HOVER, 2 * V.b * V.l * SPAN, 2 * V.b * V.l * SPAN, 2 * V.d * SPAN])


def context(constraints: Constraints | None = None, saturation: bool = True) -> HostContext:
    return HostContext(
        vehicle=V,
        plant=PlantSettings(rotor_saturation=saturation),
        reference=Hover(),
        constraints=constraints or Constraints(),
        period=0.01,
        dt=0.001,
    )


def sample(x, u_nom, r=None, diag=None) -> HostInput:
    return HostInput(
        t=0.0,
        x=np.asarray(x, dtype=float),
        r=np.zeros(24) if r is None else r,
        u_nominal=np.asarray(u_nom, dtype=float),
        diag=np.zeros(22) if diag is None else diag,
        budget=0.01,
    )


def squared_speeds(u) -> np.ndarray:
    """Eq. (3) inverted by solving the mixing matrix, not with the package's unmix."""
    b, l, d = V.b, V.l, V.d
    M = np.array(
        [
            [b, b, b, b],
            [b * l, -b * l, -b * l, b * l],
            [b * l, b * l, -b * l, -b * l],
            [-d, d, -d, d],
        ]
    )
    return np.linalg.solve(M, np.asarray(u, dtype=float))


def closed_form(u_nom, a, b, W) -> np.ndarray:
    Winv_a = a / W
    return u_nom + Winv_a * max(0.0, b - a @ u_nom) / (a @ Winv_a)


# ---------------------------------------------------------------- one active row


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_one_active_z_row_is_the_closed_form(solver):
    lam = 2.5
    gains = CBFGains(lam_altitude=lam, w_thrust=2.0, w_roll=3.0)
    upper = 0.4
    f = CBFFilter(gains, CBFSettings(solver=solver))
    f.reset(context(Constraints(z=(-0.2, upper))))
    x = np.zeros(12)
    x[0], x[2] = 0.05, -0.03  # tilted, so c(phi) c(theta) != 1
    x[6], x[7] = 1.0 + 0.3, 0.6  # 0.3 m below the reference, falling at 0.6 m/s
    r = np.zeros(24)
    r[10], r[12] = 1.0, 0.2  # z_d, z_d''
    diag = np.zeros(22)
    diag[2], diag[5] = 0.05, -0.03  # attitude on its desired value
    u_nom = np.array([HOVER, 2e-6, -3e-6, 1e-7])  # small torques: x, y rows inactive
    # h = upper - (z - z_d); h'' + 2 lam h' + lam^2 h >= 0 with
    # z'' = g - c(phi) c(theta) U1 / m:  (c c / m) U1 >= g - z_d'' + 2 lam e' - lam^2 h
    e, de = x[6] - r[10], x[7] - r[11]
    cc = math.cos(x[0]) * math.cos(x[2])
    a = np.array([cc / V.m, 0.0, 0.0, 0.0])
    b = V.g - r[12] + 2 * lam * de - lam**2 * (upper - e)
    assert b - a @ u_nom > 0.1  # the row is violated by the nominal command
    W = gains.weights() / SCALE**2
    u = f(sample(x, u_nom, r, diag))
    np.testing.assert_allclose(u, closed_form(u_nom, a, b, W), rtol=1e-9, atol=1e-12)
    st = f.stats()
    assert st["interventions"] == 1 and st["slack_active"] == 0 and st["fallbacks"] == 0


def sympy_x_upper_row():
    """The degree-4 HOCBF row of the x upper barrier, from eq. (2) by sympy (U1 held)."""
    t = sp.Symbol("t", real=True)
    ph, th, ps = (sp.Function(n)(t) for n in ("ph", "th", "ps"))
    U1, U2, U3, U4, m, Ix, Iy, Iz, Jr, wr, lam, hi = sp.symbols(
        "U1 U2 U3 U4 m Ix Iy Iz Jr wr lam hi", real=True
    )
    p, q, s, xx, vx = sp.symbols("p q s xx vx", real=True)  # angle rates, x, x'
    P0, T0, S0 = sp.symbols("P0 T0 S0", real=True)
    xd = sp.symbols("xd0:5", real=True)
    acc = (sp.cos(ph) * sp.sin(th) * sp.cos(ps) + sp.sin(ph) * sp.sin(ps)) * U1 / m
    jerk = sp.diff(acc, t)
    snap = sp.diff(jerk, t)
    dd = {
        sp.Derivative(ph, (t, 2)): ((Iy - Iz) * q * s - Jr * q * wr + U2) / Ix,
        sp.Derivative(th, (t, 2)): ((Iz - Ix) * p * s + Jr * p * wr + U3) / Iy,
        sp.Derivative(ps, (t, 2)): ((Ix - Iy) * q * p + U4) / Iz,
    }
    d1 = {sp.Derivative(ph, t): p, sp.Derivative(th, t): q, sp.Derivative(ps, t): s}
    d0 = {ph: P0, th: T0, ps: S0}

    def plain(expr):
        return expr.subs(dd).subs(d1).subs(d0)

    h = [
        hi - (xx - xd[0]),
        -(vx - xd[1]),
        -(plain(acc) - xd[2]),
        -(plain(jerk) - xd[3]),
        -(plain(snap) - xd[4]),
    ]
    cond = h[4] + 4 * lam * h[3] + 6 * lam**2 * h[2] + 4 * lam**3 * h[1] + lam**4 * h[0]
    a = [sp.diff(cond, U) for U in (U2, U3, U4)]
    b = -cond.subs({U2: 0, U3: 0, U4: 0})
    args = (P0, p, T0, q, S0, s, xx, vx, *xd, U1, m, Ix, Iy, Iz, Jr, wr, lam, hi)
    return sp.lambdify(args, a, "math"), sp.lambdify(args, b, "math")


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_one_active_x_row_degree_4_is_the_closed_form(solver):
    """x's row (relative degree 4, in U2..U4 with U1 held) from sympy, W non-uniform."""
    lam, upper = 2.0, 0.3
    gains = CBFGains(lam_horizontal=lam, w_roll=3.0, w_pitch=0.5, w_yaw=2.0)
    f = CBFFilter(gains, CBFSettings(solver=solver))
    f.reset(context(Constraints(x=upper)))
    x = np.array([0.08, 0.3, 0.1, -0.2, 0.4, 0.1, 1.0, 0.0, 0.2, 0.35, 0.0, 0.0])
    r = np.zeros(24)
    r[0:5] = [0.0, 0.05, 0.1, -0.2, 0.5]  # x_d and four derivatives
    r[10] = 1.0
    r[15], r[16] = 0.4, 0.1  # psi_d, psi_d'
    diag = np.zeros(22)
    diag[2:8] = [0.08, 0.3, 0.0, 0.1, -0.2, 0.0]  # desired attitude = actual
    u1 = HOVER * 1.02
    u_nom = np.array([u1, 1e-5, -1e-5, 3e-6])
    # gyroscopic imbalance of the nominal command, as the filter takes it
    w = np.sqrt(squared_speeds(u_nom))
    wr = w[3] + w[1] - w[0] - w[2]
    fa, fb = sympy_x_upper_row()
    args = (*x[:6], x[8], x[9], *r[0:5], u1, V.m, V.Ix, V.Iy, V.Iz, V.Jr, wr, lam, upper)
    a = np.array([0.0, *fa(*args)])
    b = fb(*args)
    assert b - a @ u_nom > 1e-3 * math.sqrt(a @ (a * SCALE**2))  # violated by u_nom
    W = gains.weights() / SCALE**2
    u = f(sample(x, u_nom, r, diag))
    expect = closed_form(u_nom, a, b, W)
    assert np.count_nonzero(np.abs(expect - u_nom) > 1e-9 * SCALE) == 3  # W matters
    np.testing.assert_allclose((u - u_nom) / SCALE, (expect - u_nom) / SCALE, atol=1e-9)
    assert f.stats()["slack_active"] == 0


@pytest.mark.parametrize("mode", ["refined", "nominal"])
def test_x_row_holds_at_the_thrust_sent(mode):
    """The altitude barrier raises U1; "refined" rebuilds the x row at the U1 sent,
    so the sympy row (eq. 2, U1 held) binds there; "nominal" builds it at the nominal
    U1 only, a row of another thrust than the one sent."""
    lam, upper = 2.0, 0.3
    f = CBFFilter(CBFGains(lam_horizontal=lam), CBFSettings(horizontal_thrust=mode))
    f.reset(context(Constraints(x=upper, z=0.4)))
    x = np.array([0.08, 0.3, 0.1, -0.2, 0.4, 0.1, 1.3, 0.6, 0.2, 0.35, 0.0, 0.0])
    r = np.zeros(24)
    r[0:5] = [0.0, 0.05, 0.1, -0.2, 0.5]
    r[10] = 1.0
    r[15], r[16] = 0.4, 0.1
    diag = np.zeros(22)
    diag[2:8] = [0.08, 0.3, 0.0, 0.1, -0.2, 0.0]
    u_nom = np.array([HOVER, 1e-5, -1e-5, 3e-6])
    w = np.sqrt(squared_speeds(u_nom))
    wr = w[3] + w[1] - w[0] - w[2]
    u = f(sample(x, u_nom, r, diag))
    assert u[0] > 1.2 * HOVER  # the altitude barrier acted
    fa, fb = sympy_x_upper_row()
    args = (*x[:6], x[8], x[9], *r[0:5], u[0], V.m, V.Ix, V.Iy, V.Iz, V.Jr, wr, lam, upper)
    a = np.array([0.0, *fa(*args)])
    margin = (a @ u - fb(*args)) / math.sqrt(a @ (a * SCALE**2))
    if mode == "refined":  # the x row binds, at the thrust sent
        assert -1e-9 < margin < 1e-7 and f.stats()["refinements"] == 1
    else:  # it bound at the nominal thrust, which is not the one sent
        assert abs(margin) > 1e-4 and f.stats()["refinements"] == 0


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_no_active_row_returns_the_nominal_command(solver):
    """Near the reference nothing binds: u = u_nom to 1e-10 of each input's scale
    (OSQP's polished solution of an inactive set)."""
    rng = np.random.default_rng(3)
    f = CBFFilter(settings=CBFSettings(solver=solver))
    f.reset(context())
    for _ in range(50):
        x = np.zeros(12)
        x[[0, 2, 4]] = rng.uniform(-0.02, 0.02, 3)
        x[[1, 3, 5]] = rng.uniform(-0.05, 0.05, 3)
        x[6:12] = rng.uniform(-0.05, 0.05, 6)
        diag = np.zeros(22)
        diag[[2, 5]] = x[[0, 2]]
        u_nom = np.array([HOVER, 0, 0, 0]) + rng.uniform(-0.02, 0.02, 4) * SCALE
        u = f(sample(x, u_nom, diag=diag))
        assert np.all(np.abs(u - u_nom) <= 1e-10 * SCALE)
    st = f.stats()
    assert st["interventions"] == 0 and st["solves"] == 50 and st["fallbacks"] == 0


# ---------------------------------------------------------------- Lie derivatives


def trajectory_derivatives(x0, u, wr, P, order, H=4e-3, steps=40):
    """Central differences (in time) of a trajectory of paper_rhs with u and wr held,
    integrated by RK4 both ways from x0: derivatives 1..order of each state."""
    dx = np.empty(12)

    def f(xx):
        paper_rhs(xx, u[0], u[1], u[2], u[3], wr, P, dx)
        return dx.copy()

    def advance(xx, T):
        h = T / steps
        for _ in range(steps):
            k1 = f(xx)
            k2 = f(xx + h / 2 * k1)
            k3 = f(xx + h / 2 * k2)
            k4 = f(xx + h * k3)
            xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return xx

    pts = {0: x0.copy()}
    for k in (1, 2, 3):
        pts[k] = advance(pts[k - 1], H)
        pts[-k] = advance(pts[-k + 1], -H)
    fm3, fm2, fm1, f0, f1, f2, f3 = (pts[k] for k in range(-3, 4))
    d = {
        1: (-f2 + 8 * f1 - 8 * fm1 + fm2) / (12 * H),
        2: (-f2 + 16 * f1 - 30 * f0 + 16 * fm1 - fm2) / (12 * H**2),
        3: (-f3 + 8 * f2 - 13 * f1 + 13 * fm1 - 8 * fm2 + fm3) / (8 * H**3),
        4: (-f3 + 12 * f2 - 39 * f1 + 56 * f0 - 39 * fm1 + 12 * fm2 - fm3) / (6 * H**4),
    }
    return {k: d[k] for k in range(1, order + 1)}


@pytest.mark.parametrize("gyro", ["paper", "physical"])
def test_error_derivatives_match_finite_differences(gyro):
    rng = np.random.default_rng(11)
    P = pack_plant(V, PlantSettings(gyroscopic_sign=gyro))
    for _ in range(4):
        x0 = np.zeros(12)
        x0[[0, 2]] = rng.uniform(-0.4, 0.4, 2)
        x0[4] = rng.uniform(-math.pi, math.pi)
        x0[[1, 3, 5]] = rng.uniform(-2, 2, 3)
        x0[[7, 9, 11]] = rng.uniform(-1, 1, 3)
        u = np.array([HOVER * rng.uniform(0.6, 1.4), *(rng.uniform(-0.2, 0.2, 3) * SCALE[1:])])
        wr = rng.uniform(-300, 300)
        # desired signals: the reference's (x, y, z with 4 derivatives, psi with 2) and
        # the cascade's attitude (phi_d, theta_d with 2), each axis' own slots
        r = rng.uniform(-1, 1, 24)
        diag = rng.uniform(-1, 1, 22)
        desired = {  # axis -> the desired value and its derivatives
            0: diag[[2, 3, 4]],
            1: diag[[5, 6, 7]],
            2: r[[15, 16, 17]],
            3: r[10:15],
            4: r[0:5],
            5: r[5:10],
        }
        jets = error_jets(x0, r, diag, u[0], wr, V, physical_gyro=gyro != "paper")
        fd = trajectory_derivatives(x0, u, wr, P, 4)
        e_m = jets.drift + jets.G @ u
        # phi, theta, psi, z: e, e' and e'' (relative degree 2) against the trajectory's
        for axis, slot in ((0, 0), (1, 2), (2, 4), (3, 6)):
            d = desired[axis]
            np.testing.assert_allclose(jets.e[axis, :2], x0[slot : slot + 2] - d[:2])
            np.testing.assert_allclose(e_m[axis], fd[2][slot] - d[2], rtol=1e-6, atol=1e-5)
        # x, y: e to e'''' (relative degree 4, U1 held: exact with u held)
        for axis, slot in ((4, 8), (5, 10)):
            d = desired[axis]
            np.testing.assert_allclose(jets.e[axis, :2], x0[slot : slot + 2] - d[:2])
            np.testing.assert_allclose(jets.e[axis, 2], fd[2][slot] - d[2], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(jets.e[axis, 3], fd[3][slot] - d[3], rtol=1e-4, atol=1e-3)
            np.testing.assert_allclose(e_m[axis], fd[4][slot] - d[4], rtol=2e-3, atol=2e-2)


# ---------------------------------------------------------------- limits and slack


def extreme_samples(n, seed=5):
    """Large errors, rates and commands: rows that conflict with each other and the rotors."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.zeros(12)
        x[[0, 2]] = rng.uniform(-0.18, 0.18, 2)
        x[4] = rng.uniform(-0.45, 0.45)
        x[[1, 3, 5]] = rng.uniform(-3, 3, 3)
        x[6], x[8], x[10] = rng.uniform(-0.28, 0.28, 3)
        x[[7, 9, 11]] = rng.uniform(-2, 2, 3)
        u_nom = np.array([HOVER * rng.uniform(0.3, 2.5), *(rng.uniform(-1, 1, 3) * SCALE[1:])])
        yield sample(x, u_nom)


EXTREME = Constraints(phi=0.2, theta=0.2, psi=0.5, z=0.3, x=0.5, y=0.5)


@pytest.mark.parametrize("solver", ["osqp", "exact"])
def test_rotor_limits_hold_and_slack_is_counted(solver):
    f = CBFFilter(settings=CBFSettings(solver=solver))
    f.reset(context(EXTREME))
    n = 300
    for inp in extreme_samples(n):
        u = f(inp)
        assert np.all(np.isfinite(u))
        q = squared_speeds(u)
        tol = 1e-6 * V.omega_max**2
        assert np.all(q >= V.omega_min**2 - tol) and np.all(q <= V.omega_max**2 + tol)
    st = f.stats()
    # OSQP reaches its iteration limit on a few of these (retries), the exact solver not
    assert st["fallbacks"] == 0 and st["retries"] <= 0.1 * n
    assert st["interventions"] > 0 and st["slack_active"] > 0  # these states cannot all be held


def test_slack_reports_a_barrier_the_rotors_cannot_hold():
    """Falling fast at the z bound: the barrier asks more thrust than the rotors give.
    The rotors go to full speed, the row's slack is positive and counted."""
    f = CBFFilter()
    f.reset(context(Constraints(z=0.3)))
    x = np.zeros(12)
    x[6], x[7] = 0.29, 4.0
    u = f(sample(x, [HOVER, 0, 0, 0]))
    np.testing.assert_allclose(squared_speeds(u), V.omega_max**2, rtol=1e-6)
    assert f.last_slack.max() > 1.0
    assert f.stats()["slack_active"] == 1


def test_osqp_and_the_exact_solver_agree():
    """Two algorithms (ADMM with polishing; Lawson-Hanson's active set) on one QP."""
    fo = CBFFilter(settings=CBFSettings(retry_exact=False))
    fe = CBFFilter(settings=CBFSettings(solver="exact"))
    fo.reset(context(EXTREME))
    fe.reset(context(EXTREME))
    for inp in extreme_samples(100, seed=8):
        uo = fo(inp)
        ue = fe(inp)
        if fo.last_status == "solved":
            np.testing.assert_allclose(uo / SCALE, ue / SCALE, rtol=0, atol=1e-7)
    assert fo.stats()["solves"] > 90


def test_an_osqp_failure_is_retried_exactly():
    settings = CBFSettings(max_iter=10, eps_abs=1e-12, eps_rel=1e-12)
    f = CBFFilter(settings=settings)
    fe = CBFFilter(settings=CBFSettings(solver="exact"))
    f.reset(context(Constraints(z=0.3)))
    fe.reset(context(Constraints(z=0.3)))
    x = np.zeros(12)
    x[6], x[7] = 0.2, 1.0
    inp = sample(x, [HOVER, 1e-3, 0.0, 0.0])
    np.testing.assert_allclose(f(inp), fe(inp), rtol=1e-12)
    assert f.stats()["retries"] >= 1 and f.stats()["fallbacks"] == 0


def test_fallback_is_the_clipped_nominal_command_and_counted():
    settings = CBFSettings(max_iter=10, eps_abs=1e-12, eps_rel=1e-12, retry_exact=False)
    f = CBFFilter(settings=settings)
    f.reset(context(Constraints(z=0.3)))
    x = np.zeros(12)
    x[6], x[7] = 0.2, 1.0
    u_nom = np.array([3.0, 0.0, 0.0, 0.0])  # above the largest thrust
    u = f(sample(x, u_nom))
    assert f.stats()["fallbacks"] == 1
    np.testing.assert_allclose(squared_speeds(u), V.omega_max**2, rtol=1e-9)
    u = f(sample(np.full(12, np.nan), u_nom))  # a broken measurement: no NaN out
    assert np.all(np.isfinite(u)) and f.stats()["fallbacks"] == 2


def test_closed_loop_holds_a_bound_the_nominal_command_breaks():
    """A Python loop of paper_rhs at 100 Hz: thrust 15 % short of hover sinks through
    the z bound; filtered, the error stays below it."""
    P = pack_plant(V, PlantSettings())
    upper = 0.3
    dx = np.empty(12)

    def run(filt):
        x = np.zeros(12)
        worst = -1.0
        u_nom = np.array([0.85 * HOVER, 0, 0, 0])
        for _ in range(300):
            u = filt(sample(x, u_nom)) if filt else u_nom
            for _ in range(10):
                paper_rhs(x, u[0], u[1], u[2], u[3], 0.0, P, dx)
                x = x + 1e-3 * dx
            worst = max(worst, x[6])
        return worst

    f = CBFFilter()
    f.reset(context(Constraints(z=upper), saturation=False))
    assert run(None) > 2 * upper
    assert run(f) < upper


# ---------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"axes": ("phi", "w")}, "cbf.axes"),
        ({"axes": ()}, "cbf.axes"),
        ({"axes": ("z", "z")}, "cbf.axes"),
        ({"axes": "z"}, "cbf.axes"),
        ({"slack_penalty": 0.0}, "cbf.slack_penalty"),
        ({"slack_penalty": math.inf}, "cbf.slack_penalty"),
        ({"slack_tol": 0.0}, "cbf.slack_tol"),
        ({"intervention_tol": 2.0}, "cbf.intervention_tol"),
        ({"solver": "qpoases"}, "cbf.solver"),
        ({"retry_exact": 1}, "cbf.retry_exact"),
        ({"horizontal_thrust": "held"}, "cbf.horizontal_thrust"),
        ({"eps_abs": -1e-6}, "cbf.eps_abs"),
        ({"eps_rel": 1.0}, "cbf.eps_rel"),
        ({"max_iter": 2.5}, "cbf.max_iter"),
        ({"time_limit": -1.0}, "cbf.time_limit"),
    ],
)
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        CBFSettings(**kwargs)
    assert info.value.field == field


def test_bad_gains_and_filter_arguments_name_the_field():
    with pytest.raises(ConfigError) as info:
        CBFGains(lam_attitude=-1.0)
    assert info.value.field == "gains.lam_attitude"
    with pytest.raises(ConfigError) as info:
        CBFFilter("aggressive")
    assert info.value.field == "cbf.gains"
    with pytest.raises(ConfigError) as info:
        CBFFilter(settings={"axes": ("z",)})  # type: ignore[arg-type]
    assert info.value.field == "cbf.settings"


def test_only_the_chosen_axes_are_filtered():
    f = CBFFilter(settings=CBFSettings(axes=("phi", "theta")))
    f.reset(context(Constraints(z=0.3)))
    x = np.zeros(12)
    x[6], x[7] = 0.29, 4.0  # far through the z barrier, not filtered
    u_nom = np.array([HOVER, 0, 0, 0])
    np.testing.assert_allclose(f(sample(x, u_nom)), u_nom, rtol=0, atol=1e-12)


def test_the_filter_is_a_host_policy_and_needs_a_reset():
    f = CBFFilter()
    assert isinstance(f, HostPolicy)
    with pytest.raises(RuntimeError, match="reset"):
        f(sample(np.zeros(12), [HOVER, 0, 0, 0]))
    f.reset(context())
    f(sample(np.zeros(12), [HOVER, 0, 0, 0]))
    f.reset(context())  # a new run starts its counters again
    assert f.stats()["calls"] == 0


def fly_circle(filt: CBFFilter | None, cons: Constraints, T: float = 3.0) -> np.ndarray:
    """Backstepping with weak position gains on a 1 m, 2 rad/s circle, started on it, the
    plant (eq. 2, rotor limits) stepped by Euler at 1 ms, the command held for 10 ms
    (the filter's period). Returns the worst error of each axis as a fraction of its bound."""
    from dataclasses import replace

    from quadblf import _layout as L
    from quadblf.control.backstepping import Backstepping
    from quadblf.references import Circle, reference_sampler

    ref = Circle(radius=1.0, omega=2.0)
    base = Backstepping()
    g0 = base.default_gains()
    ctrl = Backstepping(gains=replace(g0, k9=0.3 * g0.k9, k11=0.3 * g0.k11))
    plant = PlantSettings(rotor_saturation=True)
    P = pack_plant(V, plant)
    rp = ref.pack()
    samp = reference_sampler(ref)
    r = np.empty(L.NREF)
    samp(rp, 0.0, r)
    x = np.zeros(12)
    x[6], x[7], x[8], x[9], x[10], x[11] = r[10], r[11], r[0], r[1], r[5], r[6]
    xc = np.zeros(ctrl.n_states)
    if filt is not None:
        filt.reset(HostContext(V, plant, ref, cons, 0.01, 0.001))
    lo, hi = cons.bounds().T
    worst = np.zeros(6)
    dx = np.empty(12)
    for k in range(int(round(T / 0.001))):
        t = k * 0.001
        out = ctrl.evaluate(t, x, ref, xc=xc, vehicle=V)
        if k % 10 == 0:
            samp(rp, t, r)
            diag = np.array([out.diagnostics.get(n, 0.0) for n in L.DIAG_NAMES])
            u = out.u if filt is None else filt(sample(x.copy(), out.u, r.copy(), diag))
            q = np.clip(squared_speeds(u), V.omega_min**2, V.omega_max**2)
            w = np.sqrt(q)
            wr = w[3] + w[1] - w[0] - w[2]
            b, l, d = V.b, V.l, V.d
            ua = (
                b * q.sum(),
                b * l * (q[0] - q[1] - q[2] + q[3]),
                b * l * (q[0] + q[1] - q[2] - q[3]),
                d * (-q[0] + q[1] - q[2] + q[3]),
            )
            e = np.array(
                [
                    x[0] - diag[2],
                    x[2] - diag[5],
                    x[4] - r[15],
                    x[6] - r[10],
                    x[8] - r[0],
                    x[10] - r[5],
                ]
            )
            worst = np.maximum(worst, np.where(e >= 0, e / hi, e / lo))
        xc = xc + 0.001 * out.state_derivative
        paper_rhs(x, *ua, wr, P, dx)
        x = x + 0.001 * dx
    return worst


def test_closed_loop_with_backstepping_holds_x_and_y_bounds():
    """The degree-4 rows in a loop with the cascade: unfiltered, the weak position loop
    leaves the 0.15 m x bound; filtered, every axis stays inside its bound."""
    cons = Constraints(phi=0.5, theta=0.5, psi=0.5, z=0.2, x=0.15, y=0.15)
    assert fly_circle(None, cons)[4] > 1.2
    f = CBFFilter()
    worst = fly_circle(f, cons)
    assert np.all(worst < 1.0), worst
    assert f.stats()["interventions"] > 0 and f.stats()["fallbacks"] == 0
