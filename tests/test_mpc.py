"""The nonlinear MPC (quadblf.control.mpc) against independent computations.

* its prediction model against quadblf's own compiled ``paper_rhs`` /
  ``rigid_body_rhs`` and a NumPy RK4 step;
* :func:`flat_attitude` plugged back into the model;
* its first solve against SciPy's SLSQP on the same discretisation, written
  here again in NumPy (single shooting: the same optimum as the policy's
  multiple shooting);
* settings refused before anything is built; forced failures fall back to a
  finite command and are counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.optimize._numdiff import approx_derivative

from quadblf.control.host import HostContext, HostInput, HostPolicy
from quadblf.control.mpc import (
    MPC_PRESETS,
    MPCPolicy,
    MPCSettings,
    MPCWeights,
    flat_attitude,
)
from quadblf.errors import ConfigError
from quadblf.layout import diagnostics
from quadblf.model.constraints import Constraints
from quadblf.model.dynamics import PlantSettings, pack_plant, paper_rhs, rigid_body_rhs
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Hover, PaperTrajectory

V = MAMBO
QH = V.m * V.g / (4.0 * V.b)  # hover squared rotor speed: the policy's w = 1


def _context(reference, *, period=0.02, constraints=None, sat=True):
    return HostContext(
        vehicle=V,
        plant=PlantSettings(rotor_saturation=sat),
        reference=reference,
        constraints=constraints or Constraints(),
        period=period,
        dt=0.001,
    )


def _input(t, x, period=0.02):
    return HostInput(
        t=t,
        x=np.asarray(x, dtype=float),
        r=np.zeros(24),
        u_nominal=np.zeros(4),
        diag=np.zeros(diagnostics.N),
        budget=period,
    )


def _mix(q):
    """Eq. (3), typed again here."""
    b, arm, d = V.b, V.l, V.d
    return np.array(
        [
            b * q.sum(),
            b * arm * (q[0] - q[1] - q[2] + q[3]),
            b * arm * (q[0] + q[1] - q[2] - q[3]),
            d * (-q[0] + q[1] - q[2] + q[3]),
        ]
    )


def _quadblf_rhs(x, w, model="paper"):
    """quadblf's compiled right-hand side at squared speeds ``QH w``."""
    q = QH * np.asarray(w, dtype=float)
    u = _mix(q)
    om = np.sign(q) * np.sqrt(np.abs(q))
    wr = om[3] + om[1] - om[0] - om[2]
    P = pack_plant(V, PlantSettings(model=model))
    dx = np.zeros(12)
    f = rigid_body_rhs if model == "rigid_body" else paper_rhs
    f(np.ascontiguousarray(x, dtype=float), u[0], u[1], u[2], u[3], wr, P, dx)
    return dx


def _random_states(rng, k):
    xs = rng.normal(size=(k, 12))
    xs[:, [0, 2]] *= 0.3  # roll, pitch (rad)
    xs[:, [1, 3, 5]] *= 5.0  # large rates so the gyroscopic and Coriolis terms count
    return xs


@pytest.fixture(scope="module")
def hover_policy():
    pol = MPCPolicy(settings=MPCSettings(horizon=15))
    pol.reset(_context(Hover(position=(0.0, 0.0, 1.0))))
    return pol


@pytest.mark.parametrize("model", ["paper", "rigid_body"])
def test_prediction_model_is_quadblfs_model(model):
    """The CasADi rhs equals quadblf's compiled rhs, and its RK4 step a NumPy RK4 of it."""
    pol = MPCPolicy(settings=MPCSettings(horizon=5, model=model))
    pol.reset(_context(Hover()))
    pb = pol.problem
    rng = np.random.default_rng(7)
    h = 0.02
    for x in _random_states(rng, 5):
        w = rng.uniform(0.3, 1.8, size=4)  # unequal rotors: w_r of a few hundred rad/s
        f_ca = np.asarray(pb.rhs(x, w)).ravel()
        f_ref = _quadblf_rhs(x, w, model)
        # the smoothed signed sqrt differs from the exact one by (eps/w)^2/4, 3e-8 of w_r
        # at w = 0.3: 1e-7 rad/s^2 of a gyroscopic term of a few rad/s^2 here (its
        # sign, or Jr, wrong would move it by the whole term)
        np.testing.assert_allclose(f_ca, f_ref, rtol=1e-7, atol=1e-9)
        k1 = _quadblf_rhs(x, w, model)
        k2 = _quadblf_rhs(x + 0.5 * h * k1, w, model)
        k3 = _quadblf_rhs(x + 0.5 * h * k2, w, model)
        k4 = _quadblf_rhs(x + h * k3, w, model)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(np.asarray(pb.step(x, w)).ravel(), x_next, rtol=1e-7, atol=1e-9)


def test_flat_attitude_gives_the_reference_acceleration():
    """At the flat attitude and the implied thrust, the model accelerates as asked."""
    rng = np.random.default_rng(3)
    P = pack_plant(V, PlantSettings())
    accs = rng.uniform(-3.0, 3.0, size=(20, 3))
    yaws = rng.uniform(-math.pi, math.pi, size=20)
    phis, thetas = flat_attitude(accs, yaws, V.g)
    for a, psi, phi, th in zip(accs, yaws, phis, thetas, strict=True):
        thrust = V.m * np.linalg.norm([a[0], a[1], V.g - a[2]])
        x = np.zeros(12)
        x[0], x[2], x[4] = phi, th, psi
        dx = np.zeros(12)
        paper_rhs(x, thrust, 0.0, 0.0, 0.0, 0.0, P, dx)
        np.testing.assert_allclose(dx[[9, 11, 7]], a, atol=1e-12)
        assert (phi, th) == pytest.approx(flat_attitude(a, psi, V.g), abs=1e-15)
    assert flat_attitude([0.0, 0.0, 0.0], 0.3, V.g) == (0.0, 0.0)


def _independent_problem(pol, ctx, t0, x0, w_start):
    """The policy's program written again in NumPy (single shooting) and solved with SLSQP."""
    w_ = pol.weights
    n = pol.settings.horizon
    h = ctx.period
    # the reference, typed here: Circle x = R cos(om t), y = R sin(om t), z const, yaw = yr t
    ref = ctx.reference
    rr, om, yr = ref.radius, ref.omega, ref.yaw_rate
    ts = t0 + h * np.arange(n + 1)
    pos = np.stack([rr * np.cos(om * ts), rr * np.sin(om * ts), np.full_like(ts, 1.0)], 1)
    vel = np.stack([-rr * om * np.sin(om * ts), rr * om * np.cos(om * ts), 0 * ts], 1)
    acc = np.stack([-rr * om**2 * np.cos(om * ts), -rr * om**2 * np.sin(om * ts), 0 * ts], 1)
    yaw = yr * ts
    # flat attitude, derived here as b = R e3 = f / |f|, phi = asin(s psi bx - c psi by)
    f = np.stack([acc[:, 0], acc[:, 1], V.g - acc[:, 2]], 1)
    bvec = f / np.linalg.norm(f, axis=1, keepdims=True)
    phi_d = np.arcsin(np.sin(yaw) * bvec[:, 0] - np.cos(yaw) * bvec[:, 1])
    theta_d = np.arctan2(np.cos(yaw) * bvec[:, 0] + np.sin(yaw) * bvec[:, 1], bvec[:, 2])

    bounds = ctx.constraints.bounds() * (1.0 - pol.settings.bound_margin)
    half = 0.5 * (bounds[:, 1] - bounds[:, 0])

    def rhs(x, w):  # eq. (2), typed here; w_r from the signed rotor speeds
        q = QH * w
        u1, u2, u3, u4 = _mix(q)
        om_ = np.sign(q) * np.sqrt(np.abs(q))
        wr = om_[3] + om_[1] - om_[0] - om_[2]
        phi, dphi, th, dth, psi, dpsi = x[:6]
        c, s = np.cos, np.sin
        return np.array(
            [
                dphi,
                ((V.Iy - V.Iz) * dth * dpsi - V.Jr * dth * wr + u2) / V.Ix,
                dth,
                ((V.Iz - V.Ix) * dphi * dpsi + V.Jr * dphi * wr + u3) / V.Iy,
                dpsi,
                ((V.Ix - V.Iy) * dth * dphi + u4) / V.Iz,
                x[7],
                V.g - c(phi) * c(th) * u1 / V.m,
                x[9],
                (c(phi) * s(th) * c(psi) + s(phi) * s(psi)) * u1 / V.m,
                x[11],
                (c(phi) * s(th) * s(psi) - s(phi) * c(psi)) * u1 / V.m,
            ]
        )

    def rollout(ws):
        xs = [np.asarray(x0, dtype=float)]
        for k in range(n):
            x, w = xs[-1], ws[k]
            k1 = rhs(x, w)
            k2 = rhs(x + 0.5 * h * k1, w)
            k3 = rhs(x + 0.5 * h * k2, w)
            k4 = rhs(x + h * k3, w)
            xs.append(x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        return np.array(xs)

    def stage(x, k):
        return (
            w_.position * np.sum((x[[8, 10, 6]] - pos[k]) ** 2)
            + w_.velocity * np.sum((x[[9, 11, 7]] - vel[k]) ** 2)
            + w_.yaw * (x[4] - yaw[k]) ** 2
            + w_.yaw_rate * (x[5] - yr) ** 2
            + w_.attitude * ((x[0] - phi_d[k]) ** 2 + (x[2] - theta_d[k]) ** 2)
            + w_.angular_rate * (x[1] ** 2 + x[3] ** 2)
        )

    # The slacks are not variables here: the policy's are zero at its optimum
    # (asserted by the caller), where its exact L1 penalty makes the soft program's
    # solution the hard one's; with them SLSQP stalls on the degenerate corner
    # (s = 0 and the error bound active together), "positive directional derivative".
    def split(v):
        return v[: 4 * n].reshape(n, 4), np.zeros((n, 6))

    def cost(v):
        ws, ss = split(v)
        xs = rollout(ws)
        j = sum(stage(xs[k], k) + w_.input * np.sum((ws[k] - 1.0) ** 2) for k in range(n))
        return j + w_.terminal * stage(xs[n], n) + w_.slack * ss.sum()

    def errors(xs):  # (n, 6) e / half in AXES order phi, theta, psi, z, x, y; nodes 1..n
        e = np.stack(
            [
                xs[1:, 0] - phi_d[1:],
                xs[1:, 2] - theta_d[1:],
                xs[1:, 4] - yaw[1:],
                xs[1:, 6] - pos[1:, 2],
                xs[1:, 8] - pos[1:, 0],
                xs[1:, 10] - pos[1:, 1],
            ],
            1,
        )
        return e / half

    def ineq(v):  # >= 0
        ws, ss = split(v)
        e = errors(rollout(ws))
        return np.concatenate(
            [(e + ss - bounds[:, 0] / half).ravel(), (bounds[:, 1] / half + ss - e).ravel()]
        )

    wlo, whi = V.omega_min**2 / QH, V.omega_max**2 / QH
    start = np.ravel(w_start)
    scale = 1e-2  # SLSQP's ftol is absolute: a cost of order 1
    res = minimize(
        lambda v: scale * cost(v),
        start,
        method="SLSQP",
        bounds=[(wlo, whi)] * (4 * n),
        jac="3-point",
        constraints=[
            {"type": "ineq", "fun": ineq, "jac": lambda v: approx_derivative(ineq, v, "3-point")}
        ],
        options={"maxiter": 500, "ftol": 1e-11},
    )
    assert res.success, res.message
    ws, ss = split(res.x)
    return res.fun / scale, ws, ss, errors(rollout(ws)), (phi_d[0], theta_d[0])


def test_first_solve_agrees_with_slsqp():
    """The first (cold) solve: same first input, same cost as SLSQP on the same program.

    The bounds on roll and pitch are tight (0.02 rad) and the start 0.3 m off the
    circle, so the optimum presses the tilt bound: the constraints and their
    sign are part of what is compared.
    """
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.5, omega=1.0, yaw_rate=0.3)
    ctx = _context(ref, constraints=Constraints(phi=0.02, theta=0.02))
    pol = MPCPolicy(settings=MPCSettings(horizon=6, tol=1e-8))
    pol.reset(ctx)
    t0 = 0.4
    x0 = np.zeros(12)
    x0[[8, 10, 6]] = [0.5 * math.cos(0.4) - 0.3, 0.5 * math.sin(0.4) + 0.1, 1.05]
    x0[4] = 0.3 * t0
    s0 = ref.evaluate(t0)  # start on the flat attitude: only the position is off
    x0[0], x0[2] = flat_attitude(s0.acceleration[0], s0.yaw[0], V.g)
    inp = _input(t0, x0)
    u = pol(inp)
    assert pol.last_status == "Solve_Succeeded"
    pb = pol.problem
    w_ipopt = pol.last_solution[pb.idx_w].reshape(6, 4)
    # SLSQP (BFGS on finite differences) crawls on this stiff program from hover
    # (it stops 2e-4 above the optimum), so it starts from the policy's plan moved
    # by 2e-2 (of hover) per rotor and step, 200 times the agreement asked below
    w_start = w_ipopt + 2e-2 * np.random.default_rng(11).standard_normal(w_ipopt.shape)
    f_ref, ws, ss, e, (phi_d0, theta_d0) = _independent_problem(pol, ctx, t0, x0, w_start)
    assert np.max(np.abs(ws - w_start)) > 2e-2  # it moved
    # the bounds on the errors hold without slack and are active at the optimum (so a
    # constrained optimum is compared: e is over the bound, 1 on it)
    assert np.all(pol.last_solution[pb.idx_s] < 1e-7)
    assert np.max(np.abs(e[:, :2])) > 0.999
    assert np.max(np.abs(e)) < 1.0 + 1e-6
    # SLSQP with central-difference gradients (step ~6e-6, error ~1e-10) stops
    # (ftol 1e-11 on the cost / 100) within ~1e-6 of the optimum in the variables
    # (hover = 1) and ~1e-9 relative in the cost; the policy's IPOPT stops at tol
    # 1e-8. Along the directions the cost is flattest (curvature ~ weights.input
    # = 0.05) a cost 1e-9 relative above the optimum allows ~1e-3 in w. So: the
    # cost to 1e-6 relative, the plan to 1e-3, the first command to 1e-4 of each
    # channel's hover scale (a wrong sign or term moves them by 1e-2 or more).
    np.testing.assert_allclose(ws, w_ipopt, atol=1e-3)
    assert pol.last_cost == pytest.approx(f_ref, rel=1e-6)
    u_ref = _mix(QH * ws[0])
    scale = np.array([V.m * V.g, V.b * V.l * QH, V.b * V.l * QH, V.d * QH])
    np.testing.assert_allclose(u / scale, u_ref / scale, atol=1e-4)
    # the diagnostics carry the flat attitude at t
    assert inp.diag[diagnostics.phi_d] == pytest.approx(phi_d0, abs=1e-12)
    assert inp.diag[diagnostics.theta_d] == pytest.approx(theta_d0, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"horizon": 4}, "mpc.horizon"),
        ({"horizon": 201}, "mpc.horizon"),
        ({"horizon": 10.0}, "mpc.horizon"),
        ({"horizon": True}, "mpc.horizon"),
        ({"model": "euler"}, "mpc.model"),
        ({"gyroscopic": "+"}, "mpc.gyroscopic"),
        ({"max_iter": 0}, "mpc.max_iter"),
        ({"limit_to_budget": 1}, "mpc.limit_to_budget"),
        ({"warm_start_duals": "yes"}, "mpc.warm_start_duals"),
        ({"slack_bound": -1.0}, "mpc.slack_bound"),
        ({"slack_bound": math.nan}, "mpc.slack_bound"),
        ({"slack_bound": "1"}, "mpc.slack_bound"),
        ({"tol": 0.0}, "mpc.tol"),
        ({"tol": 1.0}, "mpc.tol"),
        ({"bound_margin": 0.5}, "mpc.bound_margin"),
        ({"bound_margin": -0.1}, "mpc.bound_margin"),
        ({"ipopt_options": 3}, "mpc.ipopt_options"),
        ({"ipopt_options": {"mu_init": [1]}}, "mpc.ipopt_options.mu_init"),
    ],
)
def test_bad_settings_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError) as info:
        MPCSettings(**kwargs)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_bad_weights_and_arguments_raise_config_error():
    with pytest.raises(ConfigError) as info:
        MPCWeights(position=0.0)
    assert info.value.field == "gains.position"
    with pytest.raises(ConfigError) as info:
        MPCWeights(slack=-1.0)
    assert info.value.field == "gains.slack"
    MPCWeights(velocity=0.0, terminal=0.0)  # the nonnegative ones may be zero
    with pytest.raises(ConfigError):
        MPCPolicy(settings={"horizon": 10})  # type: ignore[arg-type]
    assert set(MPC_PRESETS) >= {"default"}


def test_max_iter_one_falls_back_to_hover_and_counts_it():
    pol = MPCPolicy(settings=MPCSettings(horizon=5, max_iter=1))
    pol.reset(_context(Hover(position=(0.0, 0.0, 1.0))))
    x0 = np.zeros(12)
    x0[8] = 0.5
    u = pol(_input(0.0, x0))
    assert pol.last_status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    np.testing.assert_allclose(u, [V.m * V.g, 0.0, 0.0, 0.0], atol=1e-12)
    st = pol.stats()
    assert st["fallbacks"] == 1.0 and st["solves"] == 1.0


def test_infeasible_hard_bounds_fall_back_to_the_plan(hover_policy):
    """Hard bounds (slack_bound 0) that the next node cannot meet: the previous plan's
    next input is applied, the fallback counted, the command finite."""
    pol = MPCPolicy(settings=MPCSettings(horizon=8, slack_bound=0.0))
    pol.reset(_context(Hover(position=(0.0, 0.0, 1.0))))
    x0 = np.zeros(12)
    x0[6] = 1.0
    x0[8] = 0.05
    u0 = pol(_input(0.0, x0))
    assert pol.last_status == "Solve_Succeeded"
    _, plan_u = pol.plan()
    np.testing.assert_allclose(u0, plan_u[0])
    bad = x0.copy()
    bad[0] = 0.6  # roll 0.6 rad, outside pi/10, at 0 rate: unreachable within one period
    u1 = pol(_input(0.02, bad))
    assert np.all(np.isfinite(u1))
    assert pol.stats()["fallbacks"] == 1.0
    np.testing.assert_allclose(u1, plan_u[1])
    # with free slacks the same state is solved, the slack reported
    soft = hover_policy
    soft.reset(_context(Hover(position=(0.0, 0.0, 1.0))))
    soft(_input(0.0, bad))
    assert soft.last_status == "Solve_Succeeded"
    assert soft.stats()["fallbacks"] == 0.0 and soft.stats()["slack_max"] > 0.1


def test_warm_start_and_closed_loop_hover(hover_policy):
    """A short closed loop (RK4 of quadblf's paper_rhs, held input): the error shrinks,
    warm solves take fewer iterations than the cold one, the stats are reported."""
    pol = hover_policy
    assert isinstance(pol, HostPolicy)
    pol.reset(_context(Hover(position=(0.0, 0.0, 1.0))))
    P = pack_plant(V, PlantSettings(rotor_saturation=True))
    x = np.zeros(12)
    x[6], x[8] = 1.0, 0.3
    dt, h = 0.002, 0.02
    cold_iterations = None
    for i in range(100):
        u = pol(_input(i * h, x))
        if i == 0:
            cold_iterations = pol.stats()["iterations_max"]
        q = np.clip(np.linalg.solve(_mix_matrix(), u), V.omega_min**2, V.omega_max**2)
        uu = _mix(q)
        om = np.sqrt(q)
        wr = om[3] + om[1] - om[0] - om[2]
        for _ in range(10):
            x = _rk4(x, uu, wr, P, dt)
    st = pol.stats()
    assert abs(x[8]) < 0.02 and abs(x[6] - 1.0) < 0.02
    assert st["solves"] == 100 and st["fallbacks"] == 0
    assert st["iterations_mean"] < cold_iterations
    for key in ("solve_time_median", "solve_time_p99", "over_budget", "slack_max"):
        assert math.isfinite(st[key])


def _mix_matrix():
    b, arm, d = V.b, V.l, V.d
    return np.array(
        [
            [b, b, b, b],
            [b * arm, -b * arm, -b * arm, b * arm],
            [b * arm, b * arm, -b * arm, -b * arm],
            [-d, d, -d, d],
        ]
    )


def _rk4(x, u, wr, P, dt):
    def f(xx):
        dx = np.zeros(12)
        paper_rhs(xx, u[0], u[1], u[2], u[3], wr, P, dx)
        return dx

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_paper_reference_diag_and_reset_clears():
    """On the paper reference the diagnostics hold its flat attitude; reset clears the run."""
    ref = PaperTrajectory()
    pol = MPCPolicy(settings=MPCSettings(horizon=5))
    pol.reset(_context(ref))
    inp = _input(4.0, np.zeros(12))
    pol(inp)
    s = ref.evaluate(4.0)
    phi_d, theta_d = flat_attitude(s.acceleration[0], s.yaw[0], V.g)
    assert inp.diag[diagnostics.phi_d] == phi_d and inp.diag[diagnostics.theta_d] == theta_d
    assert phi_d != 0.0 and theta_d != 0.0
    pol.reset(_context(ref))
    assert pol.stats()["solves"] == 0.0
    with pytest.raises(RuntimeError):
        pol.plan()
