"""A control-barrier-function (CBF) safety filter over a compiled controller.

:class:`CBFFilter` is a host policy (:mod:`quadblf.control.host`): at each
control sample it takes the inner controller's command ``u_nom`` and returns
the command closest to it, in a weighted norm, that keeps every filtered
tracking error ``e = actual - desired`` inside the bounds of
:class:`~quadblf.model.constraints.Constraints`, the bounds the BLF controller
of section 6 keeps by construction. The filter solves, at each sample, the
quadratic programme

.. math::

    \\min_{u, s}\\ \\tfrac12 (u - u_{nom})^T W (u - u_{nom}) + \\rho \\sum_i s_i
    + \\tfrac12 \\sum_i s_i^2

    a_i^T u + s_i \\ge b_i,\\quad s_i \\ge 0 \\quad \\text{(barrier rows)}

    \\omega_{min}^2 \\le M^{-1} u \\le \\omega_{max}^2 \\quad
    \\text{(rotor limits, when the plant saturates)}

with OSQP (or an exact solver, ``CBFSettings.solver``). The weight is
``W = diag(w_thrust / (m g)^2, w_roll / U2max^2, w_pitch / U3max^2,
w_yaw / U4max^2)``: hover thrust scales ``U1`` and the
largest torques the rotor limits allow (``U2max = U3max = 2 b l (w_max^2 -
w_min^2)``, ``U4max = 2 d (w_max^2 - w_min^2)``) scale the torques, so a unit
of each is an equally large change.

Barrier rows
------------
For each filtered axis two barriers, ``h_up = upper - e`` and
``h_lo = e - lower`` (asymmetric bounds as they are), each a high-order CBF of
the exponential form (Nguyen & Sreenath 2016; Xiao & Belta 2019) with all
poles at ``-lambda`` (``lambda`` of the axis' group in :class:`CBFGains`):

.. math::  \\sum_{k=0}^{m} \\binom{m}{k} \\lambda^{m-k} h^{(k)} \\ge 0,

where ``h^(m)`` is affine in ``u`` given the state, which makes the row
``a^T u >= b``. The model is eq. (2) (:func:`quadblf.model.dynamics.paper_rhs`)
with the controller's nominal vehicle:

``phi``, ``theta`` (relative degree 2, in ``U2``, ``U3``)
    Errors against the cascade's desired attitude ``phi_d``, ``theta_d`` of the
    inner controller's diagnostics, with its two derivatives from the same
    diagnostics (the command filter's states, exact at the sample), taken as
    given signals.
``psi`` (relative degree 2, in ``U4``)
    Against the reference's ``psi`` with ``psi'``, ``psi''`` (no wrapping of the
    angle, as the evaluator measures it).
``z`` (relative degree 2, in ``U1``)
    ``z'' = g - c(phi) c(theta) U1 / m`` (z down), against the reference's z.
``x``, ``y`` (relative degree 4, in ``U2, U3, U4``)
    ``x'' = A_x(phi, theta, psi) U1 / m`` with ``A_x = c phi s theta c psi +
    s phi s psi`` (``A_y = c phi s theta s psi - s phi c psi``). **Assumption**:
    in these rows ``U1`` is held at a value ``U1_bar`` and its derivatives are
    neglected (``U1' = U1'' = 0``, which the zero-order hold makes true between
    samples), so that ``x^(3) = (grad A . w) U1_bar / m`` and ``x^(4) =
    (w^T H_A w + grad A . w') U1_bar / m``, with ``w = (phi', theta', psi')``
    and ``w'`` affine in the torques: the row is affine in ``(U2, U3, U4)``
    and has no ``U1`` term. ``U1_bar`` is the nominal ``U1``; with
    ``CBFSettings.horizontal_thrust = "refined"`` (default), when the solved
    ``U1`` differs from it (the altitude barrier or the rotor limits moved it),
    the x, y rows are rebuilt at the solved ``U1`` and the QP solved once more,
    so the rows hold at the thrust actually sent. The reference's derivatives
    up to the fourth are used.

The rotor gyroscopic term uses the rotor-speed imbalance ``w_r`` of the
*nominal* command (its rotor speeds, clipped to the limits where the plant
saturates), with the sign of ``context.plant.gyroscopic_sign``; it is small
(``J_r / I_x ~ 2e-3``) and makes the rows exactly affine in ``u``. Wind,
drag, motor lag and the rigid-body plant's Euler-rate kinematics are not in the
filter's model (model errors for it, as for the controllers).

What the guarantee is, and is not: the rows hold the barrier conditions at the
samples, with the command then held for a period (a sampled-data filter, not a
continuous-time one), and a high-order CBF keeps ``h >= 0`` only from a state
where each intermediate function ``psi_k = (d/dt + lambda)^k h`` is
non-negative. A start, or a disturbance, outside those sets is driven back at
the rate ``lambda`` instead.

Slack
-----
Each barrier row has its own slack ``s_i >= 0`` with an exact (linear) penalty
``rho = CBFSettings.slack_penalty`` plus a unit quadratic term: while the
constraints are compatible (and ``rho`` exceeds the rows' multipliers) the slack
is exactly zero and the QP's solution is the hard-constrained one; when they
are not (the rotor limits cannot produce what a barrier asks), the QP stays
feasible and the slack says by how much the row was missed. The rotor-limit
rows have no slack. Rows are normalised (``||a_i||`` in the scaled command
units is 1), so a slack is in units of relative command change. A sample with
a slack above ``CBFSettings.slack_tol`` is counted (``slack_active``).

Solvers
-------
The QP is posed in the scaled change ``v = (u - u_nom) / scale`` (its cost is
``1/2 v^T diag(w) v``), so the nominal command is ``v = 0`` and every entry is
of order one. OSQP (default) is set up once in ``reset`` with the fixed
sparsity pattern (the barrier rows dense in ``v``, explicit zeros kept), then
at each sample updated (``Ax``, ``l``, ``u``) and solved warm-started from the
previous sample, polished, to ``eps_abs = eps_rel = 1e-7``; only the status
``solved`` is accepted. On nearly incompatible rows (large errors and rates
against the rotor limits) ADMM can reach its iteration limit: the sample is
then solved again by the exact solver (``retry_exact``, counted in
``retries``). The exact solver writes the QP as a least-distance programme and
solves it by SciPy's NNLS (Lawson-Hanson), exact to rounding; it agrees with
polished OSQP to about ``1e-11`` of each input's scale.

Counters (:meth:`CBFFilter.stats`)
----------------------------------
``calls``; ``solves`` (QP solves that succeeded, refinements included);
``retries`` (OSQP failures solved again exactly); ``fallbacks`` (samples
where no solver solved, or the inputs were not finite: the nominal command
clipped to the rotor limits was sent);
``refinements`` (second solves of the x, y rows); ``interventions`` (samples
where the relative change ``max_i |u_i - u_nom,i| / scale_i`` exceeded
``CBFSettings.intervention_tol``); ``intervention_mean`` (mean of that change
over all calls) and ``intervention_max``; ``slack_active`` and ``slack_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal, NamedTuple

import numpy as np

from .._names import AXES
from ..errors import ConfigError, check_choice, check_int, check_positive, check_range
from ..layout import diagnostics as D
from ..layout import reference as R
from ..layout import state as S
from .base import Gains
from .host import HostContext, HostInput

if TYPE_CHECKING:  # pragma: no cover
    from ..model.parameters import VehicleParams

__all__ = [
    "CBFGains",
    "CBF_PRESETS",
    "CBFSettings",
    "CBFFilter",
    "ErrorJets",
    "error_jets",
    "RELATIVE_DEGREE",
    "AXIS_GROUP",
]

SLACK_QUADRATIC = 1.0
"""Weight of the quadratic slack term, relative to the linear penalty (keeps the QP
strictly convex; the penalty stays exact, its slope at zero slack being the linear one)."""

RELATIVE_DEGREE: dict[str, int] = {"phi": 2, "theta": 2, "psi": 2, "z": 2, "x": 4, "y": 4}
"""Relative degree of each axis' error in the command, as the filter's rows use it."""

AXIS_GROUP: dict[str, str] = {
    "phi": "attitude",
    "theta": "attitude",
    "psi": "yaw",
    "z": "altitude",
    "x": "horizontal",
    "y": "horizontal",
}
"""The gain group (``CBFGains.lam_<group>``) of each axis."""


@dataclass(frozen=True)
class CBFGains(Gains):
    """Class-K rates and command weights of the CBF filter.

    Parameters
    ----------
    lam_attitude, lam_yaw, lam_altitude, lam_horizontal : float
        The rate ``lambda`` (1/s) of the linear class-K functions of the roll
        and pitch, yaw, altitude, and x, y barriers: the barrier polynomial is
        ``(s + lambda)^m`` (``m`` the axis' relative degree). A larger rate lets
        the error approach its bound faster before the filter acts.

        Two things size them. (i) The two rows of an axis leave ``e^(m)`` an
        interval of width ``lambda^m (upper - lower)`` at every state: it must be
        wider than what the inner controller and the reference ask (for x, y the
        reference's own snap, e.g. ``R w^4`` on a circle, and the snap the
        attitude loop's angular accelerations make, ``~ g theta''``), or the
        filter intervenes at every sample and fights the cascade. With x, y
        bounds of 0.15 m and ``lambda = 3`` the window is 24 m/s^4 (about
        2.5 rad/s^2 of pitch acceleration): backstepping on a 1 m, 2 rad/s
        circle then left the bound *more* than unfiltered; with ``lambda = 6``
        (389 m/s^4) it stayed inside where unfiltered it did not. (ii) A
        high-order CBF holds ``h >= 0`` only from states where every
        ``psi_k = (d/dt + lambda)^k h >= 0``: a start with a reference
        acceleration the vehicle does not have (``psi_2 = h'' + 2 lambda h' +
        lambda^2 h``) needs ``lambda^2 h`` to cover it.
    w_thrust, w_roll, w_pitch, w_yaw : float
        Multipliers of the QP weights of ``U1 .. U4`` on top of the scaling by
        hover thrust and the largest torques (1: a relative change costs the
        same in every input).
    """

    lam_attitude: float = 12.0
    lam_yaw: float = 4.0
    lam_altitude: float = 3.0
    lam_horizontal: float = 6.0
    w_thrust: float = 1.0
    w_roll: float = 1.0
    w_pitch: float = 1.0
    w_yaw: float = 1.0

    def rate(self, axis: str) -> float:
        """The class-K rate ``lambda`` of ``axis`` (one of :data:`~quadblf._names.AXES`)."""
        return float(getattr(self, "lam_" + AXIS_GROUP[axis]))

    def weights(self) -> np.ndarray:
        """The four weight multipliers ``(w_thrust, w_roll, w_pitch, w_yaw)``."""
        return np.array([self.w_thrust, self.w_roll, self.w_pitch, self.w_yaw])


CBF_PRESETS: dict[str, CBFGains] = {
    "default": CBFGains(),
    "fast": CBFGains(lam_attitude=24.0, lam_yaw=8.0, lam_altitude=6.0, lam_horizontal=12.0),
}
"""Named gain sets: ``default``, and ``fast`` (twice the rates: the errors may come
closer to their bounds before the filter acts, and the window each axis leaves is
``2^m`` times wider; for tight bounds)."""


@dataclass(frozen=True)
class CBFSettings:
    """How the CBF filter is built and solved (every value checked on construction).

    Parameters
    ----------
    axes : tuple of str
        The axes whose errors are filtered, a non-empty subset of
        ``("phi", "theta", "psi", "z", "x", "y")`` without repeats. Default: all.
    slack_penalty : float
        Linear penalty ``rho`` on each barrier row's slack, in ``[1, 1e9]``
        (exact: no slack while the rows are compatible and ``rho`` exceeds
        their multipliers). Default ``1e3``.
    slack_tol : float
        A slack above this counts the sample in ``slack_active``, in
        ``(0, 1)``. Default ``1e-5``.
    intervention_tol : float
        A relative command change above this counts the sample in
        ``interventions``, in ``(0, 1)``. Default ``1e-4``.
    solver : {"osqp", "exact"}
        The QP solver: OSQP 1.x (default; set up once per run, warm-started,
        polished), or ``"exact"``: the same QP as a least-distance programme
        solved by SciPy's non-negative least squares (Lawson-Hanson active set,
        finite and exact to rounding; slower).
    retry_exact : bool
        Where OSQP does not reach ``solved`` (its iteration or time limit, on
        nearly incompatible rows), solve the sample again with the exact
        solver (counted in ``retries``) before falling back. Default True.
    horizontal_thrust : {"refined", "nominal"}
        The held ``U1`` of the x, y rows: the nominal one, or (``"refined"``)
        rebuilt at the solved ``U1`` and solved once more when they differ.
    eps_abs, eps_rel : float
        OSQP's tolerances, in ``(0, 1e-2]``. Default ``1e-7`` each (with
        polishing, the active set's solution is exact to rounding).
    max_iter : int
        OSQP's iteration limit, in ``[10, 1000000]``. Default 2000: where ADMM
        has not converged by then, the exact retry is faster than more
        iterations (p99 per call 1.6 ms instead of 4.9 ms with 10000, on
        samples with conflicting rows).
    time_limit : float
        OSQP's time limit per solve (s), ``>= 0``; ``0`` (default): none.
    """

    axes: tuple[str, ...] = AXES
    slack_penalty: float = 1.0e3
    slack_tol: float = 1.0e-5
    intervention_tol: float = 1.0e-4
    solver: Literal["osqp", "exact"] = "osqp"
    retry_exact: bool = True
    horizontal_thrust: Literal["refined", "nominal"] = "refined"
    eps_abs: float = 1.0e-7
    eps_rel: float = 1.0e-7
    max_iter: int = 2000
    time_limit: float = 0.0

    def __post_init__(self) -> None:
        axes = self.axes
        allowed_axes = "a non-empty tuple of distinct axes among " + ", ".join(AXES)
        if isinstance(axes, str) or not isinstance(axes, tuple | list) or not axes:
            raise ConfigError("cbf.axes", axes, allowed_axes)
        for a in axes:
            if not isinstance(a, str) or a not in AXES:
                raise ConfigError("cbf.axes", axes, allowed_axes)
        if len(set(axes)) != len(axes):
            raise ConfigError("cbf.axes", axes, allowed_axes)
        object.__setattr__(self, "axes", tuple(a for a in AXES if a in axes))
        object.__setattr__(
            self, "slack_penalty", check_range("cbf.slack_penalty", self.slack_penalty, 1.0, 1e9)
        )
        for name in ("slack_tol", "intervention_tol"):
            v = check_range(
                f"cbf.{name}", getattr(self, name), 0.0, 1.0, low_open=True, high_open=True
            )
            object.__setattr__(self, name, v)
        check_choice("cbf.solver", self.solver, ("osqp", "exact"))
        if not isinstance(self.retry_exact, bool):
            raise ConfigError("cbf.retry_exact", self.retry_exact, "true or false")
        check_choice("cbf.horizontal_thrust", self.horizontal_thrust, ("refined", "nominal"))
        for name in ("eps_abs", "eps_rel"):
            v = check_range(f"cbf.{name}", getattr(self, name), 0.0, 1e-2, low_open=True)
            object.__setattr__(self, name, v)
        object.__setattr__(self, "max_iter", check_int("cbf.max_iter", self.max_iter, 10, 1000000))
        object.__setattr__(
            self,
            "time_limit",
            check_positive("cbf.time_limit", self.time_limit, "s", allow_zero=True),
        )


class ErrorJets(NamedTuple):
    """The error derivatives the barrier rows are built from, per axis (AXES order).

    Attributes
    ----------
    e : (6, 4) array
        ``e, e', e'', e'''`` of each axis (the first ``m`` are meaningful,
        ``m`` its relative degree; the rest are zero).
    drift : (6,) array
        The part of ``e^(m)`` that does not depend on the command.
    G : (6, 4) array
        Its gradient in ``[U1, U2, U3, U4]``: ``e^(m) = drift + G @ u``.
    """

    e: np.ndarray
    drift: np.ndarray
    G: np.ndarray


def _model(vehicle: VehicleParams, physical_gyro: bool) -> tuple[float, ...]:
    jr = -vehicle.Jr if physical_gyro else vehicle.Jr
    return (vehicle.m, vehicle.Ix, vehicle.Iy, vehicle.Iz, vehicle.g, jr)


def _jets(
    x: np.ndarray,
    r: np.ndarray,
    diag: np.ndarray,
    u1_bar: float,
    wr: float,
    model: tuple[float, ...],
    e: np.ndarray,
    drift: np.ndarray,
    G: np.ndarray,
) -> None:
    """Fill ``e``, ``drift``, ``G`` (see :class:`ErrorJets`); the hot path of the filter."""
    m, ix, iy, iz, g, jr = model
    phi = x[S.phi]
    dphi = x[S.phi_dot]
    th = x[S.theta]
    dth = x[S.theta_dot]
    psi = x[S.psi]
    dpsi = x[S.psi_dot]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    # angular accelerations of eq. (2): w' = f + (U2/Ix, U3/Iy, U4/Iz)
    f_phi = ((iy - iz) * dth * dpsi - jr * dth * wr) / ix
    f_th = ((iz - ix) * dphi * dpsi + jr * dphi * wr) / iy
    f_psi = (ix - iy) * dth * dphi / iz
    G.fill(0.0)
    e.fill(0.0)
    # roll, pitch against the cascade's desired attitude
    e[0, 0] = phi - diag[D.phi_d]
    e[0, 1] = dphi - diag[D.phi_d_dot]
    drift[0] = f_phi - diag[D.phi_d_ddot]
    G[0, 1] = 1.0 / ix
    e[1, 0] = th - diag[D.theta_d]
    e[1, 1] = dth - diag[D.theta_d_dot]
    drift[1] = f_th - diag[D.theta_d_ddot]
    G[1, 2] = 1.0 / iy
    e[2, 0] = psi - r[R.psi]
    e[2, 1] = dpsi - r[R.psi_dot]
    drift[2] = f_psi - r[R.psi_ddot]
    G[2, 3] = 1.0 / iz
    # altitude (z down)
    e[3, 0] = x[S.z] - r[R.z]
    e[3, 1] = x[S.z_dot] - r[R.z_dot]
    drift[3] = g - r[R.z_ddot]
    G[3, 0] = -cphi * cth / m
    # x, y: A(phi, theta, psi) U1_bar / m, U1 held
    k = u1_bar / m
    # A_x, its gradient (phi, theta, psi) and Hessian
    ax = cphi * sth * cpsi + sphi * spsi
    ay = cphi * sth * spsi - sphi * cpsi
    gx = (-sphi * sth * cpsi + cphi * spsi, cphi * cth * cpsi, -cphi * sth * spsi + sphi * cpsi)
    gy = (-sphi * sth * spsi - cphi * cpsi, cphi * cth * spsi, ax)
    # Hessians: [pp, tt, ss, pt, ps, ts]
    hx = (
        -ax,
        -cphi * sth * cpsi,
        -ax,
        -sphi * cth * cpsi,
        sphi * sth * spsi + cphi * cpsi,
        -cphi * cth * spsi,
    )
    hy = (
        -ay,
        -cphi * sth * spsi,
        -ay,
        -sphi * cth * spsi,
        -sphi * sth * cpsi + cphi * spsi,
        cphi * cth * cpsi,
    )
    for row, a, gr, h, p in ((4, ax, gx, hx, R.x), (5, ay, gy, hy, R.y)):
        pos = S.x if row == 4 else S.y
        e[row, 0] = x[pos] - r[p]
        e[row, 1] = x[pos + 1] - r[p + 1]
        e[row, 2] = a * k - r[p + 2]
        e[row, 3] = (gr[0] * dphi + gr[1] * dth + gr[2] * dpsi) * k - r[p + 3]
        quad = (
            h[0] * dphi * dphi
            + h[1] * dth * dth
            + h[2] * dpsi * dpsi
            + 2.0 * (h[3] * dphi * dth + h[4] * dphi * dpsi + h[5] * dth * dpsi)
        )
        drift[row] = (quad + gr[0] * f_phi + gr[1] * f_th + gr[2] * f_psi) * k - r[p + 4]
        G[row, 1] = gr[0] * k / ix
        G[row, 2] = gr[1] * k / iy
        G[row, 3] = gr[2] * k / iz


def error_jets(
    x: np.ndarray,
    r: np.ndarray,
    diag: np.ndarray,
    u1_held: float,
    wr: float = 0.0,
    vehicle: VehicleParams | None = None,
    *,
    physical_gyro: bool = False,
) -> ErrorJets:
    """The error derivatives of every axis as the filter's rows use them.

    Parameters
    ----------
    x : (12,) array
        Paper-form state (z down).
    r : (24,) array
        Reference sample (:mod:`quadblf.layout.reference`).
    diag : (22,) array
        Diagnostics holding the desired attitude ``phi_d, theta_d`` and their
        two derivatives.
    u1_held : float
        The ``U1`` held in the x, y rows (N).
    wr : float
        Rotor-speed imbalance (rad/s) of the gyroscopic term.
    vehicle : VehicleParams, optional
        The model (default :data:`~quadblf.model.parameters.MAMBO`).
    physical_gyro : bool
        The physical sign of the gyroscopic term (``gyroscopic_sign = "physical"``).

    Returns
    -------
    ErrorJets
        ``e^(m) = drift + G @ u`` per axis, with the lower derivatives.
    """
    if vehicle is None:
        from ..model.parameters import MAMBO

        vehicle = MAMBO
    e = np.zeros((6, 4))
    drift = np.zeros(6)
    G = np.zeros((6, 4))
    _jets(
        np.asarray(x, dtype=float),
        np.asarray(r, dtype=float),
        np.asarray(diag, dtype=float),
        float(u1_held),
        float(wr),
        _model(vehicle, physical_gyro),
        e,
        drift,
        G,
    )
    return ErrorJets(e, drift, G)


def _binomial_rates(m: int, lam: float) -> np.ndarray:
    """``c_k = binom(m, k) lambda^(m-k)``, k = 0..m-1: the coefficients of ``(s + lambda)^m``."""
    return np.array([math.comb(m, k) * lam ** (m - k) for k in range(m)])


class CBFFilter:
    """A CBF safety filter over the inner controller's command (a host policy).

    See the module docstring for the formulation. Build it, give it to the host
    simulator with an inner controller; ``reset`` sets the QP up for the run.

    Parameters
    ----------
    gains : CBFGains or str
        The class-K rates and weights, or the name of a :data:`CBF_PRESETS` entry.
    settings : CBFSettings
        Which axes, slack, tolerances and solver options.

    Raises
    ------
    ConfigError
        For gains or settings of the wrong type, or an unknown preset.
    """

    name: ClassVar[str] = "cbf"

    def __init__(
        self, gains: CBFGains | str = "default", settings: CBFSettings | None = None
    ) -> None:
        if isinstance(gains, str):
            if gains not in CBF_PRESETS:
                raise ConfigError("cbf.gains", gains, "a preset among " + ", ".join(CBF_PRESETS))
            gains = CBF_PRESETS[gains]
        if not isinstance(gains, CBFGains):
            raise ConfigError("cbf.gains", gains, "a CBFGains or a preset name")
        settings = CBFSettings() if settings is None else settings
        if not isinstance(settings, CBFSettings):
            raise ConfigError("cbf.settings", settings, "a CBFSettings")
        self.gains = gains
        self.settings = settings
        self._axis_idx = np.array([AXES.index(a) for a in settings.axes])
        self._solver: Any = None
        self._ready = False
        self._reset_counters()

    # ------------------------------------------------------------------ setup

    def _reset_counters(self) -> None:
        self._calls = 0
        self._solves = 0
        self._fallbacks = 0
        self._refinements = 0
        self._retries = 0
        self._interventions = 0
        self._change_sum = 0.0
        self._change_max = 0.0
        self._slack_active = 0
        self._slack_max = 0.0

    def reset(self, context: HostContext) -> None:
        """Set the QP up for a run: the model, bounds, weights and OSQP's pattern.

        Parameters
        ----------
        context : HostContext
            The run (:class:`quadblf.control.host.HostContext`).
        """
        import osqp
        import scipy.sparse as sparse

        v = context.vehicle
        plant = context.plant
        self._vehicle = v
        self._model = _model(v, plant.gyroscopic_sign == "physical")
        self._saturate = bool(plant.rotor_saturation)
        self._w2min = v.omega_min**2
        self._w2max = v.omega_max**2
        span = self._w2max - self._w2min
        self._scale = np.array(
            [v.m * v.g, 2 * v.b * v.l * span, 2 * v.b * v.l * span, 2 * v.d * span]
        )
        bounds = context.constraints.bounds()
        self._lo = bounds[self._axis_idx, 0]
        self._hi = bounds[self._axis_idx, 1]
        self._deg = [RELATIVE_DEGREE[a] for a in self.settings.axes]
        self._coef = [
            _binomial_rates(RELATIVE_DEGREE[a], self.gains.rate(a)) for a in self.settings.axes
        ]
        self._horizontal = any(a in ("x", "y") for a in self.settings.axes)
        # inverse mixer: squared speeds q = Minv @ u
        b, l, d = v.b, v.l, v.d
        self._minv = np.array(
            [
                [1 / (4 * b), 1 / (4 * b * l), 1 / (4 * b * l), -1 / (4 * d)],
                [1 / (4 * b), -1 / (4 * b * l), 1 / (4 * b * l), 1 / (4 * d)],
                [1 / (4 * b), -1 / (4 * b * l), -1 / (4 * b * l), -1 / (4 * d)],
                [1 / (4 * b), 1 / (4 * b * l), -1 / (4 * b * l), 1 / (4 * d)],
            ]
        )
        self._mmix = np.linalg.inv(self._minv)
        # QP in the scaled change v = (u - u_nom) / scale; z = [v (4), s (nr)]
        nr = 2 * len(self.settings.axes)
        self._nr = nr
        n = 4 + nr
        wts = self.gains.weights()
        P = sparse.diags(
            np.concatenate([wts, np.full(nr, SLACK_QUADRATIC * self.settings.slack_penalty)]),
            format="csc",
        )
        self._q = np.concatenate([np.zeros(4), np.full(nr, self.settings.slack_penalty)])
        rows = [
            np.hstack([np.ones((nr, 4)), np.eye(nr)]),  # barrier rows: dense in v
            np.hstack([np.zeros((nr, 4)), np.eye(nr)]),
        ]  # s >= 0
        if self._saturate:
            self._lim = self._minv * self._scale[None, :] / self._w2max  # rows scaled to O(1)
            rows.append(np.hstack([self._lim, np.zeros((4, nr))]))
        pattern = np.vstack(rows)
        A = sparse.csc_matrix(pattern)
        A.sort_indices()
        self._nz_cols = np.repeat(np.arange(n), np.diff(A.indptr))
        self._nz_rows = A.indices.copy()
        self._Adense = pattern.copy()
        m_rows = pattern.shape[0]
        self._lb = np.zeros(m_rows)
        self._ub = np.full(m_rows, np.inf)
        self._Adense[:nr, :4] = 0.0
        self._Adense[:nr, 4:] = np.eye(nr)
        Ax = self._Adense[self._nz_rows, self._nz_cols]
        A = sparse.csc_matrix((Ax, A.indices, A.indptr), shape=A.shape)
        if self._saturate:
            self._lb[2 * nr :] = -1.0
            self._ub[2 * nr :] = 1.0
        s = self.settings
        self._h_isqrt = 1.0 / np.sqrt(P.diagonal())
        self._c = self._q.copy()
        self._exact_rows = np.concatenate([np.arange(m_rows), np.arange(2 * nr, m_rows)])
        self._exact_sign = np.concatenate([np.ones(m_rows), -np.ones(m_rows - 2 * nr)])
        self._ready = True
        self._solver = None
        self._jet_e = np.zeros((6, 4))
        self._jet_drift = np.zeros(6)
        self._jet_G = np.zeros((6, 4))
        self.last_slack = np.zeros(nr)
        self.last_status = ""
        self._reset_counters()
        if s.solver == "exact":
            return
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=P,
            q=self._q,
            A=A,
            l=self._lb,
            u=self._ub,
            verbose=False,
            polishing=True,
            warm_starting=True,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            **({"time_limit": s.time_limit} if s.time_limit > 0 else {}),
        )

    # --------------------------------------------------------------- per call

    def _wr(self, u: np.ndarray) -> float:
        q = self._minv @ u
        if self._saturate:
            q = np.clip(q, self._w2min, self._w2max)
        w = np.sign(q) * np.sqrt(np.abs(q))
        return float(w[3] + w[1] - w[0] - w[2])

    def _clipped(self, u: np.ndarray) -> np.ndarray:
        if not self._saturate:
            return u.copy()
        return self._mmix @ np.clip(self._minv @ u, self._w2min, self._w2max)

    def rows(
        self, x: np.ndarray, r: np.ndarray, diag: np.ndarray, u1_bar: float, wr: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The barrier rows ``a_i^T u >= b_i`` at a state (unnormalised, in ``u``).

        Parameters
        ----------
        x, r, diag : arrays
            As in :class:`~quadblf.control.host.HostInput`.
        u1_bar : float
            The ``U1`` held in the x, y rows.
        wr : float
            Rotor-speed imbalance of the gyroscopic term.

        Returns
        -------
        a : (n_rows, 4) array
        b : (n_rows,) array
            Two rows per filtered axis (upper barrier, then lower), in AXES order.
        """
        e, drift, G = self._jet_e, self._jet_drift, self._jet_G
        _jets(x, r, diag, u1_bar, wr, self._model, e, drift, G)
        nr = self._nr
        a = np.empty((nr, 4))
        b = np.empty(nr)
        for j, ax in enumerate(self._axis_idx):
            m = self._deg[j]
            c = self._coef[j]
            ej = e[ax]
            # upper: h = hi - e, h^(k) = -e^(k); lower: h = e - lo, h^(k) = e^(k)
            lower_terms = c[0] * (ej[0] - self._lo[j]) + float(c[1:] @ ej[1:m])
            upper_terms = c[0] * (self._hi[j] - ej[0]) - float(c[1:] @ ej[1:m])
            a[2 * j] = -G[ax]
            b[2 * j] = drift[ax] - upper_terms
            a[2 * j + 1] = G[ax]
            b[2 * j + 1] = -drift[ax] - lower_terms
        return a, b

    def _solve(
        self, inp: HostInput, u_nom: np.ndarray, u1_bar: float, wr: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        import osqp

        nr = self._nr
        a, b = self.rows(inp.x, inp.r, inp.diag, u1_bar, wr)
        a_s = a * self._scale[None, :]
        rhs = b - a @ u_nom
        norm = np.sqrt(np.einsum("ij,ij->i", a_s, a_s))
        ok = norm > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, norm, 1.0), 1.0)
        self._Adense[:nr, :4] = a_s * inv[:, None]
        self._lb[:nr] = rhs * inv
        if self._saturate:
            q = self._minv @ u_nom
            self._lb[2 * nr :] = (self._w2min - q) / self._w2max
            self._ub[2 * nr :] = (self._w2max - q) / self._w2max
        z = None
        if self._solver is not None:
            self._solver.update(
                Ax=self._Adense[self._nz_rows, self._nz_cols], l=self._lb, u=self._ub
            )
            res = self._solver.solve(raise_error=False)
            self.last_status = str(res.info.status)
            if res.info.status_val == osqp.SolverStatus.OSQP_SOLVED and res.x is not None:
                z = res.x
            elif self.settings.retry_exact:
                self._retries += 1
                z = self._solve_exact()
        else:
            z = self._solve_exact()
        if z is None or not np.all(np.isfinite(z)):
            return None
        self._solves += 1
        return u_nom + self._scale * z[:4], np.maximum(z[4:], 0.0)

    def _solve_exact(self) -> np.ndarray | None:
        """The same QP, exactly: as a least-distance programme solved by NNLS.

        ``min 1/2 z^T H z + c^T z`` s.t. ``C z >= d`` (H diagonal) is, with
        ``w = H^(1/2) z + H^(-1/2) c``, ``min 1/2 |w|^2`` s.t. ``M w <= f``
        (``M = -C H^(-1/2)``, ``f = -d - C H^(-1) c``), whose solution is
        ``w = -r[:n] / r[n]`` for the residual ``r = [M^T; f^T] y + e_n`` of
        the non-negative least squares ``min_{y >= 0} |r|`` (Lawson & Hanson,
        *Solving Least Squares Problems*, ch. 23; Bemporad, IEEE TAC 2016).
        Lawson-Hanson's active set ends in finitely many steps.
        """
        from scipy.optimize import nnls

        C = self._Adense[self._exact_rows] * self._exact_sign[:, None]
        d = np.where(self._exact_sign > 0, self._lb[self._exact_rows], -self._ub[self._exact_rows])
        M = -C * self._h_isqrt[None, :]
        f = -d - C @ (self._c * self._h_isqrt**2)
        n = M.shape[1]
        E = np.vstack([M.T, f[None, :]])
        target = np.zeros(n + 1)
        target[n] = -1.0
        try:
            y, _ = nnls(E, target, maxiter=50 * E.shape[1])
        except RuntimeError:  # iteration limit
            self.last_status = "exact: iteration limit"
            return None
        res = E @ y - target
        if not abs(res[n]) > 1e-12:
            self.last_status = "exact: infeasible"
            return None
        w = -res[:n] / res[n]
        self.last_status = "exact: solved"
        return (w - self._c * self._h_isqrt) * self._h_isqrt

    def __call__(self, inp: HostInput) -> np.ndarray:
        """The filtered command ``[U1, U2, U3, U4]`` at this sample.

        Parameters
        ----------
        inp : HostInput
            The sample (:class:`quadblf.control.host.HostInput`).

        Returns
        -------
        (4,) array
            Finite: the QP's solution, or the nominal command clipped to the
            rotor limits where no solver solved (counted in ``fallbacks``).
        """
        if not self._ready:
            raise RuntimeError("CBFFilter.reset(context) must be called before the first sample")
        self._calls += 1
        u_nom = np.asarray(inp.u_nominal, dtype=float)
        finite = (
            np.all(np.isfinite(u_nom))
            and np.all(np.isfinite(inp.x))
            and np.all(np.isfinite(inp.r))
            and np.all(np.isfinite(inp.diag))
        )
        out = None
        if finite:
            wr = self._wr(u_nom)
            out = self._solve(inp, u_nom, float(u_nom[0]), wr)
            if (
                out is not None
                and self._horizontal
                and self.settings.horizontal_thrust == "refined"
                and abs(out[0][0] - u_nom[0]) > 1e-9 * self._scale[0]
            ):
                self._refinements += 1
                out = self._solve(inp, u_nom, float(out[0][0]), wr)
        if out is None:
            self._fallbacks += 1
            base = u_nom if np.all(np.isfinite(u_nom)) else np.array([self._scale[0], 0, 0, 0])
            u = self._clipped(base)
            self.last_slack = np.zeros(self._nr)
        else:
            u, slack = out
            self.last_slack = slack
            smax = float(slack.max()) if slack.size else 0.0
            self._slack_max = max(self._slack_max, smax)
            if smax > self.settings.slack_tol:
                self._slack_active += 1
        if np.all(np.isfinite(u_nom)):
            change = float(np.max(np.abs(u - u_nom) / self._scale))
            self._change_sum += change
            self._change_max = max(self._change_max, change)
            if change > self.settings.intervention_tol:
                self._interventions += 1
        return u

    def stats(self) -> dict[str, float]:
        """Counters of the run (see the module docstring)."""
        calls = max(self._calls, 1)
        return {
            "calls": float(self._calls),
            "solves": float(self._solves),
            "fallbacks": float(self._fallbacks),
            "refinements": float(self._refinements),
            "retries": float(self._retries),
            "interventions": float(self._interventions),
            "intervention_mean": self._change_sum / calls,
            "intervention_max": self._change_max,
            "slack_active": float(self._slack_active),
            "slack_max": self._slack_max,
        }
