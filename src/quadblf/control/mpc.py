"""Nonlinear model predictive control on the host (CasADi + IPOPT).

:class:`MPCPolicy` is a :class:`~quadblf.control.host.HostPolicy`: at each
control sample it solves, from the measured state, a nonlinear program over a
horizon of ``N`` control periods and applies the first input of the plan.

Formulation
-----------
Decision variables
    The states ``X_0 .. X_N`` (12 each, multiple shooting), the squared rotor
    speeds ``q_k = q_h w_k`` (``w_k`` 4 each, ``k = 0 .. N-1``; scaled by the
    hover value ``q_h = m g / (4 b)`` so that hover is ``w = 1``), and slacks
    ``s_k >= 0`` (6 each, ``k = 1 .. N``, one per constrained axis).
Dynamics
    The model (eq. 2 of the paper, :func:`quadblf.model.dynamics.paper_rhs`, or
    the rigid body, :func:`~quadblf.model.dynamics.rigid_body_rhs`) with
    ``U = mix(q)`` (eq. 3), discretised with one RK4 step per control period
    (the input held, as the plant holds it): ``X_{k+1} = RK4(X_k, w_k)`` and
    ``X_0 = x`` the measured state. The rotor imbalance of the gyroscopic term
    is ``w_r = w4 + w2 - w1 - w3`` of the signed rotor speeds, with the signed
    square root smoothed as ``q / (q^2 + eps^2)^(1/4)`` (``eps = 1e-4 q_h``:
    exact to a part in 10^4 away from ``q = 0``, and differentiable).
Inputs
    With ``context.plant.rotor_saturation`` the box
    ``omega_min^2 <= q_i <= omega_max^2``; without it (the paper's plant, which
    realises any ``U``) ``q_i`` is free (negative values mean reversed rotors,
    which the unsaturated plant realises too).
Constraints on the tracking errors
    For ``k = 1 .. N`` and each axis ``j`` of ``(phi, theta, psi, z, x, y)``:
    ``lower_j - s_kj h_j <= e_kj <= upper_j + s_kj h_j`` with ``e = actual -
    desired``, ``h_j = (upper_j - lower_j) / 2`` the half-width (the slack is
    a fraction of the bound, homogeneous over the axes), ``0 <= s <=
    slack_bound``. The desired roll and pitch are the reference's flat
    attitude (:func:`flat_attitude`). The L1 penalty ``weights.slack * sum s``
    is exact: when the hard problem is feasible and the weight exceeds its
    multipliers, the slacks are zero at the optimum.
Cost
    ``sum_{k<N} l(X_k, k) + weights.input |w_k - 1|^2 + weights.terminal
    l(X_N, N) + weights.slack sum s`` with ``l = weights.position |p - p_d|^2
    + weights.velocity |v - v_d|^2 + weights.yaw (psi - psi_d)^2 +
    weights.yaw_rate (psi' - psi_d')^2 + weights.attitude ((phi - phi_d)^2 +
    (theta - theta_d)^2) + weights.angular_rate (phi'^2 + theta'^2)``.
Solver
    IPOPT through ``casadi.nlpsol`` on an SX graph (exact Hessian, MUMPS),
    built once in :meth:`MPCPolicy.reset`; each call only updates the
    parameter vector (measured state, reference over the horizon) and the
    warm start (the previous primal plan and multipliers shifted one period).
Fallback
    A solve that does not end in ``Solve_Succeeded`` or
    ``Solved_To_Acceptable_Level`` (or that exceeds the budget when
    :attr:`MPCSettings.limit_to_budget`) is not applied: the next input of the
    last successful plan is (hover when none is left), and ``stats()`` counts
    it in ``fallbacks``.

With the rigid-body model, state slots 1, 3, 5 of the prediction hold the
body rates ``p, q, r`` (the measured Euler-angle rates are converted), and
the rate terms of the cost weigh them.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .._names import AXES
from ..errors import ConfigError, check_choice, check_int, check_positive, check_range
from ..layout import diagnostics, state
from .base import Gains

if TYPE_CHECKING:  # pragma: no cover
    from ..model.parameters import VehicleParams
    from .host import HostContext, HostInput

__all__ = [
    "MPCWeights",
    "MPC_PRESETS",
    "MPCSettings",
    "MPCPolicy",
    "flat_attitude",
    "NREF_NODE",
]

NREF_NODE = 10
"""Reference values per horizon node in the parameter vector:
``x, y, z, x', y', z', psi, psi', phi_d, theta_d``."""

_SMOOTH_SQRT_EPS = 1e-4  # of the scaled squared speed w (hover = 1)
_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class MPCWeights(Gains):
    """The weights of the MPC's cost (see the module docstring for the cost).

    Parameters
    ----------
    position : float
        On ``|p - p_d|^2`` (1/m^2).
    velocity : float
        On ``|v - v_d|^2`` (s^2/m^2).
    yaw : float
        On ``(psi - psi_d)^2`` (1/rad^2).
    yaw_rate : float
        On ``(psi' - psi_d')^2``.
    attitude : float
        On ``(phi - phi_d)^2 + (theta - theta_d)^2`` against the flat attitude.
    angular_rate : float
        On ``phi'^2 + theta'^2``.
    input : float
        On ``|w - 1|^2``, ``w`` the squared rotor speeds over their hover value.
    terminal : float
        Factor of the stage state cost at the last node.
    slack : float
        L1 penalty on the slacks of the error bounds (per unit of slack, a
        fraction of the bound's half-width).
    """

    nonnegative: ClassVar[frozenset[str]] = frozenset(
        {"velocity", "yaw_rate", "attitude", "angular_rate", "terminal"}
    )

    position: float = 40.0
    velocity: float = 4.0
    yaw: float = 10.0
    yaw_rate: float = 0.1
    attitude: float = 0.5
    angular_rate: float = 0.02
    input: float = 0.05
    terminal: float = 10.0
    slack: float = 1.0e4


MPC_PRESETS: dict[str, MPCWeights] = {
    "default": MPCWeights(),
    "smooth": MPCWeights(position=10.0, velocity=4.0, attitude=1.0, angular_rate=0.1, input=0.2),
    "aggressive": MPCWeights(position=200.0, velocity=10.0, angular_rate=0.005, input=0.01),
}
"""Named weight sets: ``default`` flies the paper scenario; ``smooth`` trades
tracking for gentler attitude; ``aggressive`` the reverse."""


@dataclass(frozen=True)
class MPCSettings:
    """How the MPC's program is built and solved.

    Parameters
    ----------
    horizon : int
        Steps ``N`` of the prediction, each one control period long; 5 to 200.
        Default 15 (0.3 s at the default 50 Hz): its solves fit the 20-ms period
        on the 2-core development machine at the 99th percentile, N = 25's did not
        (``docs/constraints.md``).
    model : {"paper", "rigid_body"}
        The prediction model: eq. (2) or the full rigid body.
    gyroscopic : {"paper", "physical", "none"}
        Sign of the rotor gyroscopic term in the prediction (the paper's, the
        physical one, or the term neglected).
    max_iter : int
        IPOPT's iteration limit per solve; 1 to 10000.
    limit_to_budget : bool
        Stop each solve at the call's budget (IPOPT's ``max_wall_time`` and
        ``max_cpu_time`` set to the control period) and treat a call that
        took longer as failed. ``False`` (default): results do not depend on
        the machine's speed; overruns are still counted (``over_budget``).
    slack_bound : float
        Upper bound on each slack (a fraction of the bound's half-width);
        ``0`` makes the error bounds hard, ``math.inf`` (default) leaves the
        slacks free.
    tol : float
        IPOPT's ``tol``; in (0, 1).
    warm_start_duals : bool
        Also warm-start IPOPT's multipliers (``warm_start_init_point``).
    bound_margin : float
        Fraction of each error bound kept clear in the predictions (the
        bounds are enforced at the nodes only, and the evaluator counts an
        error on the bound as outside); in [0, 0.5).
    ipopt_options : mapping of str to str, int or float
        Further IPOPT options (without the ``ipopt.`` prefix), applied last.

    Raises
    ------
    ConfigError
        Naming the field and its allowed values, for any bad setting.
    """

    horizon: int = 15
    model: str = "paper"
    gyroscopic: str = "paper"
    max_iter: int = 100
    limit_to_budget: bool = False
    slack_bound: float = math.inf
    tol: float = 1e-6
    warm_start_duals: bool = True
    bound_margin: float = 0.05
    ipopt_options: Any = ()

    def __post_init__(self) -> None:
        check_int("mpc.horizon", self.horizon, 5, 200)
        check_choice("mpc.model", self.model, ("paper", "rigid_body"))
        check_choice("mpc.gyroscopic", self.gyroscopic, ("paper", "physical", "none"))
        check_int("mpc.max_iter", self.max_iter, 1, 10000)
        if not isinstance(self.limit_to_budget, bool):
            raise ConfigError("mpc.limit_to_budget", self.limit_to_budget, "true or false")
        if not isinstance(self.warm_start_duals, bool):
            raise ConfigError("mpc.warm_start_duals", self.warm_start_duals, "true or false")
        sb = self.slack_bound
        if not (isinstance(sb, int | float) and not isinstance(sb, bool)) or math.isnan(sb):
            raise ConfigError("mpc.slack_bound", sb, "a number >= 0, or inf (free slacks)")
        if sb != math.inf:
            check_positive("mpc.slack_bound", sb, allow_zero=True)
        check_range("mpc.tol", self.tol, 0.0, 1.0, low_open=True, high_open=True)
        check_range("mpc.bound_margin", self.bound_margin, 0.0, 0.5, high_open=True)
        opts = self.ipopt_options
        items = opts.items() if isinstance(opts, Mapping) else opts
        try:
            pairs = tuple(sorted((k, v) for k, v in items))
        except (TypeError, ValueError):
            raise ConfigError(
                "mpc.ipopt_options", opts, "a table of IPOPT option names to values"
            ) from None
        for k, v in pairs:
            if (
                not isinstance(k, str)
                or not isinstance(v, str | int | float)
                or isinstance(v, bool)
            ):
                raise ConfigError(f"mpc.ipopt_options.{k}", v, "a string or a number")
        if pairs:
            _probe_ipopt_options(pairs)
        object.__setattr__(self, "ipopt_options", pairs)
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "max_iter", int(self.max_iter))
        object.__setattr__(self, "slack_bound", float(sb))
        object.__setattr__(self, "tol", float(self.tol))


def _probe_ipopt_options(pairs: tuple[tuple[str, Any], ...]) -> None:
    """Refuse IPOPT options that IPOPT refuses (an unknown name, a value of the wrong
    type, or one it cannot use, such as a linear solver not built in), by building and
    solving a one-variable program with them: before any run, not at its first sample."""
    import casadi as ca

    x = ca.SX.sym("x")
    opts: dict[str, Any] = {
        "ipopt": {**dict(pairs), "print_level": 0, "sb": "yes"},
        "print_time": False,
    }
    field = "mpc.ipopt_options"
    try:
        solver = ca.nlpsol("ipopt_options_probe", "ipopt", {"x": x, "f": (x - 1) ** 2}, opts)
        solver(x0=0.0)
    except RuntimeError as exc:
        why = re.sub(r"^.*?\.cpp:\d+: ", "", str(exc).strip().splitlines()[-1])
        raise ConfigError(field, dict(pairs), f"options IPOPT accepts ({why})") from None
    status = solver.stats().get("return_status", "")
    if status in ("Invalid_Option", "Invalid_Problem_Definition", "Internal_Error"):
        raise ConfigError(field, dict(pairs), f"options IPOPT can use (it answered {status})")


def flat_attitude(acc: Any, yaw: Any, g: float) -> tuple[Any, Any]:
    """The roll and pitch whose thrust direction gives the acceleration ``acc``.

    From the translational rows of eq. (2) (z down):
    ``x'' = (c phi s theta c psi + s phi s psi) U1/m``,
    ``y'' = (c phi s theta s psi - s phi c psi) U1/m``,
    ``z'' = g - c phi c theta U1/m``, the thrust per unit mass is
    ``T b = (x'', y'', g - z'')`` with ``b = R e3``; rotating ``b`` by
    ``-psi`` about z gives ``(c phi s theta, -s phi, c phi c theta)``.

    Parameters
    ----------
    acc : (3,) or (n, 3) array_like
        Reference acceleration ``(x'', y'', z'')`` (m/s^2, z down).
    yaw : float or (n,) array_like
        Reference yaw ``psi_d`` (rad).
    g : float
        Gravitational acceleration (m/s^2).

    Returns
    -------
    phi_d, theta_d : float or (n,) arrays
        The flat attitude (rad); the thrust it needs is ``m |T b|``.
    """
    a = np.asarray(acc, dtype=float)
    psi = np.asarray(yaw, dtype=float)
    bx, by, bz = a[..., 0], a[..., 1], g - a[..., 2]
    c, s = np.cos(psi), np.sin(psi)
    bxr = c * bx + s * by  # T c phi s theta
    byr = -s * bx + c * by  # -T s phi
    phi = np.arctan2(-byr, np.hypot(bxr, bz))
    theta = np.arctan2(bxr, bz)
    if phi.ndim == 0:
        return float(phi), float(theta)
    return phi, theta


def _build_rhs(ca: Any, vehicle: VehicleParams, model: str, gyroscopic: str) -> Any:
    """CasADi function ``f(x (12), w (4)) -> x'`` of the prediction model."""
    x = ca.SX.sym("x", 12)
    w = ca.SX.sym("w", 4)
    m, ix, iy, iz, g = vehicle.m, vehicle.Ix, vehicle.Iy, vehicle.Iz, vehicle.g
    b, arm, d = vehicle.b, vehicle.l, vehicle.d
    qh = vehicle.m * vehicle.g / (4.0 * vehicle.b)
    q = qh * w
    u1 = b * (q[0] + q[1] + q[2] + q[3])
    u2 = b * arm * (q[0] - q[1] - q[2] + q[3])
    u3 = b * arm * (q[0] + q[1] - q[2] - q[3])
    u4 = d * (-q[0] + q[1] - q[2] + q[3])
    eps2 = _SMOOTH_SQRT_EPS**2
    om = [math.sqrt(qh) * w[i] / (w[i] ** 2 + eps2) ** 0.25 for i in range(4)]
    wr = om[3] + om[1] - om[0] - om[2]
    jr = {"paper": vehicle.Jr, "physical": -vehicle.Jr, "none": 0.0}[gyroscopic]
    phi, th, psi = x[0], x[2], x[4]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(th), ca.sin(th)
    cpsi, spsi = ca.cos(psi), ca.sin(psi)
    if model == "rigid_body":
        p, qq, r = x[1], x[3], x[5]
        tth = sth / cth
        ang = [
            p + sphi * tth * qq + cphi * tth * r,
            ((iy - iz) * qq * r - jr * qq * wr + u2) / ix,
            cphi * qq - sphi * r,
            ((iz - ix) * p * r + jr * p * wr + u3) / iy,
            (sphi * qq + cphi * r) / cth,
            ((ix - iy) * p * qq + u4) / iz,
        ]
    else:
        dphi, dth, dpsi = x[1], x[3], x[5]
        ang = [
            dphi,
            ((iy - iz) * dth * dpsi - jr * dth * wr + u2) / ix,
            dth,
            ((iz - ix) * dphi * dpsi + jr * dphi * wr + u3) / iy,
            dpsi,
            ((ix - iy) * dth * dphi + u4) / iz,
        ]
    trans = [
        x[7],
        g - cphi * cth * u1 / m,
        x[9],
        (cphi * sth * cpsi + sphi * spsi) * u1 / m,
        x[11],
        (cphi * sth * spsi - sphi * cpsi) * u1 / m,
    ]
    return ca.Function("mpc_rhs", [x, w], [ca.vertcat(*ang, *trans)], ["x", "w"], ["xdot"])


def _build_rk4(ca: Any, rhs: Any, h: float) -> Any:
    """One RK4 step of ``rhs`` over ``h`` with the input held."""
    x = ca.SX.sym("x", 12)
    w = ca.SX.sym("w", 4)
    k1 = rhs(x, w)
    k2 = rhs(x + 0.5 * h * k1, w)
    k3 = rhs(x + 0.5 * h * k2, w)
    k4 = rhs(x + h * k3, w)
    xn = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("mpc_rk4", [x, w], [xn], ["x", "w"], ["x_next"])


# error e = actual - desired of each axis in AXES order: (state slot, reference column)
_AXIS_SLOTS = {
    "phi": (state.phi, 8),
    "theta": (state.theta, 9),
    "psi": (state.psi, 6),
    "z": (state.z, 2),
    "x": (state.x, 0),
    "y": (state.y, 1),
}


@dataclass
class _Problem:
    """The built NLP and its fixed data (one per :meth:`MPCPolicy.reset`)."""

    solver: Any
    rhs: Any
    step: Any
    cost: Any
    n: int
    nz: int
    ng: int
    lbz: np.ndarray
    ubz: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    hover: np.ndarray  # (4,) w at hover (ones)
    q_hover: float
    idx_x: slice
    idx_w: slice
    idx_s: slice


def _build_problem(context: HostContext, weights: MPCWeights, settings: MPCSettings) -> _Problem:
    import casadi as ca

    veh = context.vehicle
    n = settings.horizon
    h = float(context.period)
    rhs = _build_rhs(ca, veh, settings.model, settings.gyroscopic)
    step = _build_rk4(ca, rhs, h)
    X = ca.SX.sym("X", 12, n + 1)
    W = ca.SX.sym("W", 4, n)
    S = ca.SX.sym("S", 6, n)
    P = ca.SX.sym("P", 12 + NREF_NODE * (n + 1))
    x0 = P[:12]
    R = ca.reshape(P[12:], NREF_NODE, n + 1)
    bounds = context.constraints.bounds() * (1.0 - settings.bound_margin)
    half = 0.5 * (bounds[:, 1] - bounds[:, 0])
    wt = weights

    def stage(xk: Any, rk: Any) -> Any:
        ep = xk[[state.x, state.y, state.z]] - rk[0:3]
        ev = xk[[state.x_dot, state.y_dot, state.z_dot]] - rk[3:6]
        return (
            wt.position * ca.sumsqr(ep)
            + wt.velocity * ca.sumsqr(ev)
            + wt.yaw * (xk[state.psi] - rk[6]) ** 2
            + wt.yaw_rate * (xk[state.psi_dot] - rk[7]) ** 2
            + wt.attitude * ((xk[state.phi] - rk[8]) ** 2 + (xk[state.theta] - rk[9]) ** 2)
            + wt.angular_rate * (xk[state.phi_dot] ** 2 + xk[state.theta_dot] ** 2)
        )

    J = 0
    g = [X[:, 0] - x0]
    for k in range(n):
        J += stage(X[:, k], R[:, k]) + wt.input * ca.sumsqr(W[:, k] - 1.0)
        g.append(step(X[:, k], W[:, k]) - X[:, k + 1])
    J += wt.terminal * stage(X[:, n], R[:, n])
    J += wt.slack * ca.sum1(ca.vec(S))
    lbg = [np.zeros(12 * (n + 1))]
    ubg = [np.zeros(12 * (n + 1))]
    for k in range(1, n + 1):
        xk, rk, sk = X[:, k], R[:, k], S[:, k - 1]
        e = ca.vertcat(
            *[(xk[_AXIS_SLOTS[a][0]] - rk[_AXIS_SLOTS[a][1]]) / half[j] for j, a in enumerate(AXES)]
        )
        g.append(e + sk)  # >= lower / half
        g.append(e - sk)  # <= upper / half
        lbg += [bounds[:, 0] / half, np.full(6, -np.inf)]
        ubg += [np.full(6, np.inf), bounds[:, 1] / half]
    z = ca.vertcat(ca.vec(X), ca.vec(W), ca.vec(S))
    gg = ca.vertcat(*g)
    nz = int(z.shape[0])
    nx_all = 12 * (n + 1)
    idx_x = slice(0, nx_all)
    idx_w = slice(nx_all, nx_all + 4 * n)
    idx_s = slice(nx_all + 4 * n, nz)
    qh = veh.m * veh.g / (4.0 * veh.b)
    lbz = np.full(nz, -np.inf)
    ubz = np.full(nz, np.inf)
    if context.plant.rotor_saturation:
        lbz[idx_w] = veh.omega_min**2 / qh
        ubz[idx_w] = veh.omega_max**2 / qh
    lbz[idx_s] = 0.0
    ubz[idx_s] = settings.slack_bound
    opts: dict[str, Any] = {
        "expand": True,
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": settings.max_iter,
        "ipopt.tol": settings.tol,
        "ipopt.acceptable_tol": max(settings.tol * 100.0, 1e-4),
        "ipopt.acceptable_iter": 5,
        # the program is scaled by construction (w = 1 at hover, errors over their
        # bounds): MUMPS' own scaling costs more than it saves (7.7 vs 12 ms a solve),
        # and so does IPOPT's gradient-based scaling, which divides the cost by 100
        # (its slack weight's gradient, 1e4, over nlp_scaling_max_gradient): 3.42 ->
        # 1.69 iterations a warm solve with mu_init 1e-5 below (docs/constraints.md)
        "ipopt.mumps_permuting_scaling": 0,
        "ipopt.mumps_scaling": 0,
        "ipopt.nlp_scaling_method": "none",
    }
    if settings.warm_start_duals:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6,
                "ipopt.mu_init": 1e-5,
            }
        )
    opts.update({f"ipopt.{k}": v for k, v in settings.ipopt_options})
    if settings.limit_to_budget:
        opts["ipopt.max_wall_time"] = float(context.period)
        opts["ipopt.max_cpu_time"] = float(context.period)
    nlp = {"x": z, "p": P, "f": J, "g": gg}
    solver = ca.nlpsol("mpc", "ipopt", nlp, opts)
    cost = ca.Function("mpc_cost", [z, P], [J])
    return _Problem(
        solver=solver,
        rhs=rhs,
        step=step,
        cost=cost,
        n=n,
        nz=nz,
        ng=int(gg.shape[0]),
        lbz=lbz,
        ubz=ubz,
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
        hover=np.ones(4),
        q_hover=qh,
        idx_x=idx_x,
        idx_w=idx_w,
        idx_s=idx_s,
    )


@dataclass
class _RunStats:
    solves: int = 0
    fallbacks: int = 0
    over_budget: int = 0
    iterations: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    slack_max: float = 0.0


class MPCPolicy:
    """Nonlinear MPC as a host policy (formulation in the module docstring).

    Parameters
    ----------
    weights : MPCWeights, optional
        The cost's weights; default ``MPC_PRESETS["default"]``.
    settings : MPCSettings, optional
        Horizon, model and solver settings; default ``MPCSettings()``.

    Notes
    -----
    ``reset(context)`` builds the program (a few hundred ms); each call then
    solves it once. Measured on a shared 2-core AMD EPYC (load 0.8-1.0), paper
    reference, the Mambo with rotor limits, N = 15 at 50 Hz: 4.3 ms a call at the
    median of a 30-s run (1.2 IPOPT iterations on average), 6.9 CPU-s for the run
    (``benchmarks/mpc_solver_options.py``); a cold first solve 20-110 ms.
    After a call, :attr:`last_status`, :attr:`last_cost` and
    :meth:`plan` describe the solve.
    """

    def __init__(
        self, weights: MPCWeights | None = None, settings: MPCSettings | None = None
    ) -> None:
        if weights is not None and not isinstance(weights, MPCWeights):
            raise ConfigError("mpc.weights", weights, "an MPCWeights")
        if settings is not None and not isinstance(settings, MPCSettings):
            raise ConfigError("mpc.settings", settings, "an MPCSettings")
        self.weights = weights if weights is not None else MPC_PRESETS["default"]
        self.settings = settings if settings is not None else MPCSettings()
        self._problem: _Problem | None = None
        self._context: HostContext | None = None
        self._stats = _RunStats()
        self._z: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._plan_w: np.ndarray | None = None  # (N, 4) last successful plan
        self._plan_age = 0
        self.last_status = ""
        self.last_cost = math.nan
        self.last_solution: np.ndarray | None = None

    # -- HostPolicy -------------------------------------------------------
    def reset(self, context: HostContext) -> None:
        """Build the program for this run and clear the warm start and counters.

        Parameters
        ----------
        context : HostContext
            The run: nominal vehicle, plant settings, reference, error bounds,
            control period (the prediction's interval).
        """
        if not context.period > 0.0:
            raise ConfigError("mpc.period", context.period, "a control period > 0 (s)")
        self._context = context
        context.reference.evaluate(0.0)  # compile its sampler now, not in the first call
        self._problem = _build_problem(context, self.weights, self.settings)
        self._stats = _RunStats()
        self._z = None
        self._lam_x = None
        self._lam_g = None
        self._plan_w = None
        self._plan_age = 0
        self.last_status = ""
        self.last_cost = math.nan
        self.last_solution = None

    def __call__(self, inp: HostInput) -> np.ndarray:
        """Solve from the measured state and return ``[U1, U2, U3, U4]`` (4 finite floats).

        Parameters
        ----------
        inp : HostInput
            The sample; ``diag[phi_d]``, ``diag[theta_d]`` are set to the flat
            attitude of the reference at ``inp.t``.
        """
        pb, ctx = self._problem, self._context
        if pb is None or ctx is None:
            raise RuntimeError("MPCPolicy: call reset(context) before the first sample")
        t0 = time.perf_counter()
        n = pb.n
        p, x0 = self._parameters(inp.t, np.asarray(inp.x, dtype=float))
        inp.diag[diagnostics.phi_d] = p[12 + 8]
        inp.diag[diagnostics.theta_d] = p[12 + 9]
        z0, lam_x, lam_g = self._initial_guess(x0)
        args: dict[str, Any] = {
            "x0": z0,
            "p": p,
            "lbx": pb.lbz,
            "ubx": pb.ubz,
            "lbg": pb.lbg,
            "ubg": pb.ubg,
        }
        if lam_x is not None and self.settings.warm_start_duals:
            args["lam_x0"] = lam_x
            args["lam_g0"] = lam_g
        sol = pb.solver(**args)
        st = pb.solver.stats()
        elapsed = time.perf_counter() - t0
        status = str(st.get("return_status", ""))
        self.last_status = status
        s = self._stats
        s.solves += 1
        iters = int(st.get("iter_count", 0))  # garbage when IPOPT did not start
        s.iterations.append(iters if 0 <= iters <= self.settings.max_iter else 0)
        s.times.append(elapsed)
        over = elapsed > inp.budget
        s.over_budget += int(over)
        # IPOPT relaxes the bounds by 1e-8 (bound_relax_factor): project, so that the
        # slacks are >= 0 and the cost is the program's at the plan applied
        z = np.clip(np.asarray(sol["x"]).ravel(), pb.lbz, pb.ubz)
        ok = status in _SUCCESS and bool(np.all(np.isfinite(z)))
        if ok and self.settings.limit_to_budget and over:
            ok = False
        if ok:
            self._z = z
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
            self._plan_w = z[pb.idx_w].reshape(n, 4)
            self._plan_age = 0
            self.last_cost = float(pb.cost(z, p))
            self.last_solution = z
            s.slack_max = max(s.slack_max, float(np.max(z[pb.idx_s], initial=0.0)))
            w = self._plan_w[0]
        else:
            s.fallbacks += 1
            self._plan_age += 1
            if self._plan_w is not None and self._plan_age < n:
                w = self._plan_w[self._plan_age]
            else:
                w = pb.hover
        return self._mix(w)

    def stats(self) -> dict[str, float]:
        """Counters of the run.

        Returns
        -------
        dict
            ``solves``, ``fallbacks``, ``over_budget`` (calls longer than their
            budget), ``iterations_mean``, ``iterations_max``, ``solve_time_mean``,
            ``solve_time_median``, ``solve_time_p99``, ``solve_time_max`` (s, wall
            time of the whole call), ``slack_max`` (largest slack of an applied
            plan; 0 when every error bound held in the predictions).
        """
        s = self._stats
        it = np.asarray(s.iterations, dtype=float)
        tt = np.asarray(s.times, dtype=float)
        empty = it.size == 0
        return {
            "solves": float(s.solves),
            "fallbacks": float(s.fallbacks),
            "over_budget": float(s.over_budget),
            "iterations_mean": 0.0 if empty else float(it.mean()),
            "iterations_max": 0.0 if empty else float(it.max()),
            "solve_time_mean": 0.0 if empty else float(tt.mean()),
            "solve_time_median": 0.0 if empty else float(np.median(tt)),
            "solve_time_p99": 0.0 if empty else float(np.percentile(tt, 99)),
            "solve_time_max": 0.0 if empty else float(tt.max()),
            "slack_max": float(s.slack_max),
        }

    # -- helpers ----------------------------------------------------------
    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The last successful plan: states ``(N+1, 12)`` and inputs ``[U1..U4]`` ``(N, 4)``."""
        pb = self._problem
        if pb is None or self.last_solution is None:
            raise RuntimeError("MPCPolicy: no successful solve yet")
        z = self.last_solution
        xs = z[pb.idx_x].reshape(pb.n + 1, 12)
        us = np.array([self._mix(w) for w in z[pb.idx_w].reshape(pb.n, 4)])
        return xs, us

    @property
    def problem(self) -> _Problem:
        """The built program (CasADi solver, model ``rhs``, RK4 ``step``, ``cost``)."""
        if self._problem is None:
            raise RuntimeError("MPCPolicy: call reset(context) first")
        return self._problem

    def _mix(self, w: np.ndarray) -> np.ndarray:
        pb, ctx = self._problem, self._context
        assert pb is not None and ctx is not None
        v = ctx.vehicle
        q = pb.q_hover * np.asarray(w, dtype=float)
        u = np.array(
            [
                v.b * (q[0] + q[1] + q[2] + q[3]),
                v.b * v.l * (q[0] - q[1] - q[2] + q[3]),
                v.b * v.l * (q[0] + q[1] - q[2] - q[3]),
                v.d * (-q[0] + q[1] - q[2] + q[3]),
            ]
        )
        if not np.all(np.isfinite(u)):  # never NaN out
            self._stats.fallbacks += 1
            u = self._mix(pb.hover) if not np.array_equal(w, pb.hover) else np.zeros(4)
        return u

    def _parameters(self, t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parameter vector ``[x0, reference per node]`` and the prediction's x0."""
        pb, ctx = self._problem, self._context
        assert pb is not None and ctx is not None
        n = pb.n
        times = t + ctx.period * np.arange(n + 1)
        ref = ctx.reference.evaluate(times)
        phi_d, theta_d = flat_attitude(ref.acceleration, ref.yaw, ctx.vehicle.g)
        rows = np.empty((n + 1, NREF_NODE))
        rows[:, 0:3] = ref.position
        rows[:, 3:6] = ref.velocity
        rows[:, 6] = ref.yaw
        rows[:, 7] = ref.yaw_rate
        rows[:, 8] = phi_d
        rows[:, 9] = theta_d
        x0 = x.copy()
        if self.settings.model == "rigid_body":
            phi, th = x[state.phi], x[state.theta]
            dphi, dth, dpsi = x[state.phi_dot], x[state.theta_dot], x[state.psi_dot]
            x0[state.phi_dot] = dphi - math.sin(th) * dpsi
            x0[state.theta_dot] = math.cos(phi) * dth + math.sin(phi) * math.cos(th) * dpsi
            x0[state.psi_dot] = -math.sin(phi) * dth + math.cos(phi) * math.cos(th) * dpsi
        return np.concatenate([x0, rows.ravel()]), x0

    def _initial_guess(
        self, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The previous plan shifted one period (or a hover roll-out when none)."""
        pb = self._problem
        assert pb is not None
        n = pb.n
        if self._z is None:
            xs = np.tile(x0, (n + 1, 1))
            ws = np.ones((n, 4))
            ss = np.zeros((n, 6))
            return np.concatenate([xs.ravel(), ws.ravel(), ss.ravel()]), None, None
        shift = min(self._plan_age + 1, n)
        z = self._z
        xs = z[pb.idx_x].reshape(n + 1, 12)
        ws = z[pb.idx_w].reshape(n, 4)
        ss = z[pb.idx_s].reshape(n, 6)
        xs = np.vstack([xs[shift:], np.repeat(xs[-1:], shift, axis=0)])
        xs[0] = x0
        ws = np.vstack([ws[shift:], np.repeat(ws[-1:], shift, axis=0)])
        ss = np.vstack([ss[shift:], np.repeat(ss[-1:], shift, axis=0)])
        zg = np.concatenate([xs.ravel(), ws.ravel(), ss.ravel()])
        lx, lg = self._shift_duals(shift)
        return zg, lx, lg

    def _shift_duals(self, shift: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        pb = self._problem
        assert pb is not None
        if self._lam_x is None or self._lam_g is None:
            return None, None
        n = pb.n

        def sh(v: np.ndarray, width: int) -> np.ndarray:
            b = v.reshape(-1, width)
            return np.vstack([b[shift:], np.repeat(b[-1:], shift, axis=0)]).ravel()

        lx = self._lam_x
        lam_x = np.concatenate([sh(lx[pb.idx_x], 12), sh(lx[pb.idx_w], 4), sh(lx[pb.idx_s], 6)])
        lg = self._lam_g
        ndyn = 12 * (n + 1)
        lam_g = np.concatenate([sh(lg[:ndyn], 12), sh(lg[ndyn:], 12)])
        return lam_x, lam_g
