"""Adaptive backstepping, paper section 5, with consistent laws (docs/paper-errata.md).

Every channel has the form ``x1' = x2``, ``x2' = f0 + sum_j a_j phi_j(x) + b w``
with known ``f0`` and regressors ``phi_j``, unknown constants ``a_j`` and ``b``,
and ``w`` the channel input times a known factor. With errors (desired - actual)
``e1 = y_d - x1``, ``e2 = y_d' + k1 e1 - x2`` and
``v = y_d'' + k1 (e2 - k1 e1) + e1 + k2 e2`` the law is

    w = (v - f0 - sum_j a_hat_j phi_j) / b_hat
    a_hat_j' = -gamma_j e2 phi_j,        b_hat' = -gamma_b e2 w

so that ``V = (e1^2 + e2^2)/2 + sum_j a_tilde_j^2/(2 gamma_j) + b_tilde^2/(2 gamma_b)``
has ``V' = -k1 e1^2 - k2 e2^2`` (``a_tilde = a - a_hat``). The channels:

==========  ==========================  ======================  ==================
channel     regressors (estimates)      b (estimate)            w
==========  ==========================  ======================  ==================
roll        th' psi' (a1), th' w_r (a3)  1/Ix (b1)               U2
pitch       phi' psi' (a4), phi' w_r (a6) 1/Iy (b2)              U3
yaw         th' phi' (a7)               1/Iz (b3)               U4
z           f0 = g                      1/m (b_z)               -c(phi) c(theta) U1
x           --                          1/m (b_x)               U1 U_x
y           --                          1/m (b_y)               U1 U_y
==========  ==========================  ======================  ==================

The paper's ``b_z = b4 c(phi) c(theta)`` and ``b_x = b4 U1`` (eqs. 32-34) vary
in time; the constant estimated in each translational channel is ``b4 = 1/m``
(one estimate per channel, as the paper has three), multiplied by the known
factor. Settings the paper leaves out (adaptation gains, initial estimates,
projection) are documented on :class:`Adaptive`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _layout as L
from ..errors import ConfigError, check_finite, check_positive
from ..layout import command, controller, diagnostics, nominal, reference, state
from ..model.parameters import VehicleParams
from .backstepping import channel_law
from .base import CascadeGains, Controller
from .outer import attitude_command, desired_attitude, gains_of, write_outer_diagnostics
from .registry import register
from .tuned_presets import tuned_preset

__all__ = [
    "Adaptive",
    "AdaptiveGains",
    "MAMBO_LIMITS_GAINS",
    "PARAMETER_NAMES",
    "adaptive_eval",
    "true_parameters",
]

from .._compile.jit import inline_kernel
from .._compile.jit import kernel as jit

PARAMETER_NAMES = ("a1", "a3", "b1", "a4", "a6", "b2", "a7", "b3", "b_z", "b_x", "b_y")
"""The eleven estimated quantities, in controller-state order."""

B_NAMES = ("b1", "b2", "b3", "b_z", "b_x", "b_y")
NPAR = len(PARAMETER_NAMES)
XC_EST = L.NXC_FILTER  # estimates follow the four command-filter states
E_GAMMA = controller.EXTRA
E_LO = E_GAMMA + NPAR
E_HI = E_LO + NPAR
E_DELTA = E_HI + NPAR


def true_parameters(vehicle: VehicleParams) -> np.ndarray:
    """The true values of :data:`PARAMETER_NAMES` for a vehicle (eq. 4 definitions)."""
    v = vehicle
    return np.array([v.a1, v.a3, v.b1, v.a4, v.a6, v.b2, v.a7, v.b3, v.b4, v.b4, v.b4])


@dataclass(frozen=True)
class AdaptiveGains(CascadeGains):
    """Gains of section 5; defaults are the paper's section 7.2 values."""

    k1: float = 211.0
    k2: float = 179.0
    k3: float = 211.0
    k4: float = 179.0
    k5: float = 201.0
    k6: float = 171.0
    k7: float = 2.7
    k8: float = 1.4
    k9: float = 291.0
    k10: float = 131.0
    k11: float = 57.0
    k12: float = 45.0


MAMBO_LIMITS_GAINS = AdaptiveGains(
    k1=55.0,
    k2=45.0,
    k3=52.0,
    k4=47.0,
    k5=2.0,
    k6=1.9,
    k7=2.7,
    k8=1.4,
    k9=2.8,
    k10=1.3,
    k11=2.5,
    k12=2.5,
)
"""A gain set for the real Mambo (rotor limits on): the paper's classical
backstepping gains of section 7.1, whose position loop is ten times slower than
the attitude loop. See ``docs/adaptive.md`` for why the paper's adaptive gains
fail in the cascade."""


def _pairs(field_name: str, value: Any, allowed: tuple[str, ...]) -> tuple[tuple[str, float], ...]:
    if isinstance(value, Mapping):
        items = list(value.items())
    else:
        try:
            items = [(str(k), v) for k, v in value]
        except (TypeError, ValueError):
            raise ConfigError(field_name, value, "a table of parameter name = number") from None
    out = []
    for k, v in items:
        if k not in allowed:
            raise ConfigError(f"{field_name}.{k}", v, "a parameter among " + ", ".join(allowed))
        out.append((k, check_finite(f"{field_name}.{k}", v)))
    return tuple(sorted(out))


# inlined: called with constant offsets, which numba would compile a copy for, one per constant
@inline_kernel
def _eleven(a: np.ndarray, o: int) -> tuple:
    """``a[o:o+11]`` as a tuple (no array view on the hot path)."""
    return (
        a[o],
        a[o + 1],
        a[o + 2],
        a[o + 3],
        a[o + 4],
        a[o + 5],
        a[o + 6],
        a[o + 7],
        a[o + 8],
        a[o + 9],
        a[o + 10],
    )


@jit
def project(theta: float, tau: float, lo: float, hi: float, delta: float) -> float:
    """Smooth projection of the update ``tau`` keeping ``theta`` in ``[lo, hi]``.

    Inside the boundary layer of width ``delta`` the outward update is scaled
    linearly to zero at the bound (and reverses beyond it), so the bound is
    never crossed in continuous time and the law stays Lipschitz. Unchanged
    elsewhere; with the true value inside ``[lo + delta, hi - delta]`` the
    Lyapunov derivative can only decrease.
    """
    if delta > 0.0:
        if tau > 0.0 and theta > hi - delta:
            return tau * (hi - theta) / delta
        if tau < 0.0 and theta < lo + delta:
            return tau * (theta - lo) / delta
    return tau


@jit
def adaptive_constrain(C: np.ndarray, xc: np.ndarray) -> int:
    """Discrete-time part of the projection: after each integration step, put any
    estimate that the step carried outside ``[lo, hi]`` back on the bound.

    The smooth projection in the update law already keeps the continuous-time
    estimates inside; a fixed-step integrator can still overshoot when an
    update is very fast (a stiff boundary layer). Returns how many estimates
    were moved, which the simulator reports (``projection_clips``).
    """
    n = 0
    for j in range(NPAR):
        v = xc[XC_EST + j]
        lo = C[E_LO + j]
        hi = C[E_HI + j]
        if v < lo:
            xc[XC_EST + j] = lo
            n += 1
        elif v > hi:
            xc[XC_EST + j] = hi
            n += 1
    return n


# a kernel of its own, as every other law, not inlined into its callers: numba then types
# and lowers it once instead of in the loop and in controller_start (5 s less compile, for
# a run about 5 % slower; the A/B in docs/performance.md)
@inline_kernel
def _update_estimates(
    C: np.ndarray,
    xcdot: np.ndarray,
    est: tuple,
    errors: tuple,
    rates: tuple,
    w: tuple,
    geometry: tuple,
) -> None:
    """The estimates' derivatives into ``xcdot``: theta_hat' = Proj(-gamma e2 phi_j) and
    b_hat' = Proj(-gamma e2 w), for the 11 estimates ``est`` (XC_EST order), the velocity
    errors ``(e2, e4, e6, e8, e10, e12)``, the rates ``(phi', theta', psi', Omega_r)``, the
    applied input ``w`` and ``(c(phi) c(theta), U_x, U_y)`` of the commanded attitude."""
    a1h, a3h, b1h, a4h, a6h, b2h, a7h, b3h, bzh, bxh, byh = est
    e2, e4, e6, e8, e10, e12 = errors
    dphi, dth, dpsi, wr = rates
    w1, w2, w3, w4 = w
    cc, ux_c, uy_c = geometry
    gam = _eleven(C, E_GAMMA)
    lo = _eleven(C, E_LO)
    hi = _eleven(C, E_HI)
    dl = _eleven(C, E_DELTA)
    o = XC_EST
    # docs/paper-errata.md#adaptive-roll: eq. (27) writes the b1 update with U2_bar and
    # carries the sign slip of the change of variable below eq. (21); the consistent
    # update uses e2 and the applied U2
    xcdot[o + 0] = project(a1h, -gam[0] * e2 * dth * dpsi, lo[0], hi[0], dl[0])
    xcdot[o + 1] = project(a3h, -gam[1] * e2 * dth * wr, lo[1], hi[1], dl[1])
    xcdot[o + 2] = project(b1h, -gam[2] * e2 * w2, lo[2], hi[2], dl[2])
    # docs/paper-errata.md#adaptive-pitch-yaw: eq. (30) uses e_x3 in the b2 update where
    # e_x4 belongs
    xcdot[o + 3] = project(a4h, -gam[3] * e4 * dphi * dpsi, lo[3], hi[3], dl[3])
    xcdot[o + 4] = project(a6h, -gam[4] * e4 * dphi * wr, lo[4], hi[4], dl[4])
    xcdot[o + 5] = project(b2h, -gam[5] * e4 * w3, lo[5], hi[5], dl[5])
    xcdot[o + 6] = project(a7h, -gam[6] * e6 * dth * dphi, lo[6], hi[6], dl[6])
    xcdot[o + 7] = project(b3h, -gam[7] * e6 * w4, lo[7], hi[7], dl[7])
    # docs/paper-errata.md#adaptive-translation: eqs. (32)-(34) have sign slips (-k e for
    # +k e; in eq. 32 also g) and use U_bar where the update needs w; w as in the table above
    xcdot[o + 8] = project(bzh, -gam[8] * e8 * (-cc * w1), lo[8], hi[8], dl[8])
    xcdot[o + 9] = project(bxh, -gam[9] * e10 * (w1 * ux_c), lo[9], hi[9], dl[9])
    xcdot[o + 10] = project(byh, -gam[10] * e12 * (w1 * uy_c), lo[10], hi[10], dl[10])


@jit
def adaptive_eval(
    C: np.ndarray,
    t: float,
    x: np.ndarray,
    xc: np.ndarray,
    r: np.ndarray,
    wr: float,
    u_held: np.ndarray,
    at_sample: bool,
    u_out: np.ndarray,
    xcdot: np.ndarray,
    diag: np.ndarray,
) -> tuple:
    """Adaptive backstepping law and estimate updates (signature of ``backstepping_eval``).

    The estimate derivatives use the input applied over the current step:
    the new command at a sample, the held command ``u_held`` and the held
    commanded attitude (``diag``, read only) at RK4 stages.
    """
    g = C[nominal.g]
    k = gains_of(C)
    a1h, a3h, b1h, a4h, a6h, b2h, a7h, b3h, bzh, bxh, byh = _eleven(xc, XC_EST)
    phi = x[state.phi]
    dphi = x[state.phi_dot]
    th = x[state.theta]
    dth = x[state.theta_dot]
    psi = x[state.psi]
    dpsi = x[state.psi_dot]
    cc = math.cos(phi) * math.cos(th)

    # z (eq. 32 corrected, docs/paper-errata.md#adaptive-translation):
    # z'' = g + b_z w, w = -c(phi) c(theta) U1
    vz, e7, e8 = channel_law(
        r[reference.z], r[reference.z_dot], r[reference.z_ddot], x[state.z], x[state.z_dot],
        k[6], k[7],
    )  # fmt: skip
    u1 = (g - vz) / (bzh * cc)

    # x, y (eqs. 33-34 as corrected): x'' = b_x U1 U_x
    vx, e9, e10 = channel_law(
        r[reference.x], r[reference.x_dot], r[reference.x_ddot], x[state.x], x[state.x_dot],
        k[8], k[9],
    )  # fmt: skip
    vy, e11, e12 = channel_law(
        r[reference.y], r[reference.y_dot], r[reference.y_ddot], x[state.y], x[state.y_dot],
        k[10], k[11],
    )  # fmt: skip
    u1g = u1
    guard = 0.0
    if u1g < C[controller.u1_min]:
        u1g = C[controller.u1_min]
        guard = 1.0
    ux = vx / (bxh * u1g)
    uy = vy / (byh * u1g)
    psi_d = r[reference.psi]
    if at_sample:
        phi_c, theta_c, limited = attitude_command(ux, uy, psi_d, C[controller.max_tilt])
        cpstc = math.cos(phi_c) * math.sin(theta_c)
        spc = math.sin(phi_c)
    else:
        # between samples the commanded attitude is held (the simulator passes the sample's diag)
        phi_c, theta_c, limited = (
            diag[diagnostics.phi_c],
            diag[diagnostics.theta_c],
            diag[diagnostics.tilt_limited],
        )
        cpstc, spc = diag[diagnostics.cphi_c_stheta_c], diag[diagnostics.sphi_c]
    # the virtual inputs actually commanded (after the tilt limit) drive the x/y estimates
    sp = math.sin(psi_d)
    cp = math.cos(psi_d)
    ux_c = cpstc * cp + spc * sp
    uy_c = cpstc * sp - spc * cp
    ad = desired_attitude(C, xc, r, phi_c, theta_c, xcdot)

    # attitude (eqs. 28, 30, 31)
    v2, e1, e2 = channel_law(ad[0], ad[1], ad[2], phi, dphi, k[0], k[1])
    v3, e3, e4 = channel_law(ad[3], ad[4], ad[5], th, dth, k[2], k[3])
    v4, e5, e6 = channel_law(
        psi_d, r[reference.psi_dot], r[reference.psi_ddot], psi, dpsi, k[4], k[5]
    )
    u2 = (v2 - a1h * dth * dpsi - a3h * dth * wr) / b1h
    u3 = (v3 - a4h * dphi * dpsi - a6h * dphi * wr) / b2h
    u4 = (v4 - a7h * dth * dphi) / b3h

    if at_sample:
        u_out[command.U1] = u1
        u_out[command.U2] = u2
        u_out[command.U3] = u3
        u_out[command.U4] = u4
        w1, w2, w3, w4 = u1, u2, u3, u4
    else:
        w1, w2, w3, w4 = u_held[0], u_held[1], u_held[2], u_held[3]

    est = (a1h, a3h, b1h, a4h, a6h, b2h, a7h, b3h, bzh, bxh, byh)
    errors = (e2, e4, e6, e8, e10, e12)
    _update_estimates(C, xcdot, est, errors, (dphi, dth, dpsi, wr), (w1, w2, w3, w4),
                      (cc, ux_c, uy_c))  # fmt: skip

    if at_sample:
        write_outer_diagnostics(
            diag,
            phi_c,
            theta_c,
            ad,
            0.5 * (e1 * e1 + e2 * e2 + e3 * e3 + e4 * e4 + e5 * e5 + e6 * e6),
            0.5 * (e7 * e7 + e8 * e8 + e9 * e9 + e10 * e10 + e11 * e11 + e12 * e12),
            guard,
            limited,
        )
        diag[diagnostics.cphi_c_stheta_c] = cpstc
        diag[diagnostics.sphi_c] = spc
    return controller.OK, -1, 0.0


@register
@dataclass(frozen=True, kw_only=True)
class Adaptive(Controller):
    """Adaptive backstepping (paper section 5) for all six channels.

    Parameters
    ----------
    gains : AdaptiveGains
        Paper defaults ``k1..k12 = 211, 179, 211, 179, 201, 171, 2.7, 1.4, 291,
        131, 57, 45``. :data:`MAMBO_LIMITS_GAINS` is the documented alternative.
    gamma : float
        Adaptation gain, the same for every estimate unless overridden in
        ``gammas``. The paper uses one ``gamma`` but never gives its value.
        Default 0.05 (``docs/adaptive.md``): the Lyapunov bound gives a
        relative estimate excursion of at most ``sqrt(2 gamma V(0))`` (0.64
        for the paper's 1 m altitude step), the altitude estimate still
        converges within the 30-s paper run, and the peak heave force stays
        under the Mambo's 1.31 N with 30 % mass error; with 0.2 it reaches
        2.8 N, and attitude estimates drift under fast transients.
    normalize : bool
        If True (default), the gain of estimate ``theta`` is
        ``gamma * theta_nominal^2``: the estimates span five orders of
        magnitude (``b1 = 1/Ix ~ 1.7e4``, ``a3 ~ -1.8e-3``), and this scaling
        makes every estimate move at the same *relative* rate for the same
        contribution to the acceleration. False applies ``gamma`` as is (the
        paper's literal reading).
    gammas : mapping of str to float
        Per-estimate overrides of ``gamma`` (keys in :data:`PARAMETER_NAMES`);
        normalised like ``gamma``.
    initial : mapping of str to float
        Initial estimates as multiples of the nominal value; default 1 (the
        controller starts from its nominal model).
    b_interval : (float, float)
        Projection interval of every ``b`` estimate (``b1, b2, b3, b_z, b_x,
        b_y``) as multiples of its nominal value; default ``(0.25, 4.0)``
        (mass or inertia between a quarter and four times nominal). Must satisfy
        ``0 < low < 1 < high`` so that ``u = U_bar / b_hat`` never divides by a
        number near zero.
    boundary_layer : float
        Width of the smooth projection's boundary layer as a fraction of the
        interval (default 0.05): inside it the outward adaptation rate is
        scaled linearly to zero at the bound, so the estimate never crosses it
        and the update stays Lipschitz.
    outer, nominal
        See :class:`~quadblf.control.base.Controller`. ``nominal`` is the model
        the controller starts from; the plant may differ (that is what the
        estimates are for).
    """

    name = "adaptive"
    kind = 1
    law = staticmethod(adaptive_eval)
    constrain = staticmethod(adaptive_constrain)
    states_need_plant = True
    extra_states = tuple(f"{n}_hat" for n in PARAMETER_NAMES)
    reference = "paper section 5, corrected as in docs/adaptive.md"
    label = "adaptive"
    colour = "tab:orange"
    paper_section = 5
    presets = {
        "paper": AdaptiveGains(),
        "mambo": MAMBO_LIMITS_GAINS,
        "tuned": tuned_preset("adaptive", AdaptiveGains),  # docs/tuning.md
    }
    default_preset = "mambo"
    positive_slots = slice(L.C_K, L.C_K + 12)
    # the recommended preset (default_preset); Adaptive(gains="paper") for another
    gains: AdaptiveGains = field(default_factory=lambda: Adaptive.default_gains())
    gamma: float = 0.05
    normalize: bool = True
    gammas: Any = ()
    initial: Any = ()
    b_interval: tuple[float, float] = (0.25, 4.0)
    boundary_layer: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "gamma", check_positive("controller.gamma", self.gamma))
        if not isinstance(self.normalize, bool):
            raise ConfigError("controller.normalize", self.normalize, "true or false")
        gammas = _pairs("controller.gammas", self.gammas, PARAMETER_NAMES)
        for k, v in gammas:
            check_positive(f"controller.gammas.{k}", v)
        object.__setattr__(self, "gammas", gammas)
        object.__setattr__(
            self, "initial", _pairs("controller.initial", self.initial, PARAMETER_NAMES)
        )
        try:
            lo, hi = (float(v) for v in self.b_interval)
        except (TypeError, ValueError):
            raise ConfigError(
                "controller.b_interval", self.b_interval, "two numbers [low, high]"
            ) from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < 1.0 < hi):
            raise ConfigError(
                "controller.b_interval",
                self.b_interval,
                "[low, high] with 0 < low < 1 < high (x nominal)",
            )
        object.__setattr__(self, "b_interval", (lo, hi))
        bl = check_positive("controller.boundary_layer", self.boundary_layer)
        if bl >= 0.5:
            raise ConfigError("controller.boundary_layer", bl, "a fraction in (0, 0.5)")
        for name, factor in self.initial:
            if name in B_NAMES and not (lo < factor < hi):
                raise ConfigError(
                    f"controller.initial.{name}",
                    factor,
                    f"a multiple of nominal inside b_interval ({lo}, {hi})",
                )

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        allowed = ("gamma", "normalize", "gammas", "initial", "b_interval", "boundary_layer")
        out: dict[str, Any] = {}
        for key, value in table.items():
            if key not in allowed:
                raise ConfigError(
                    f"{prefix}.{key}", value, "an adaptive setting among " + ", ".join(allowed)
                )
            out[key] = tuple(value) if key == "b_interval" and isinstance(value, list) else value
        return out

    # -- controller interface -----------------------------------------------------
    def nominal_parameters(self, vehicle: VehicleParams) -> np.ndarray:
        """Nominal values of :data:`PARAMETER_NAMES` (from the controller's model)."""
        return true_parameters(self.model(vehicle))

    def adaptation_gains(self, vehicle: VehicleParams) -> np.ndarray:
        """The gain ``gamma_theta`` of each estimate as used by the law."""
        nom = self.nominal_parameters(vehicle)
        rel = dict(self.gammas)
        g = np.array([rel.get(n, self.gamma) for n in PARAMETER_NAMES])
        if self.normalize:
            # a zero nominal (e.g. J_r = 0 gives a3 = 0) falls back to the unnormalised gain
            scale = np.where(nom != 0.0, nom**2, 1.0)
            g = g * scale
        return g

    def bounds(self, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
        """Projection bounds of each estimate (``-/+ 1e300`` for the unbounded ``a``)."""
        nom = self.nominal_parameters(vehicle)
        lo = np.full(NPAR, -1e300)
        hi = np.full(NPAR, 1e300)
        for j, n in enumerate(PARAMETER_NAMES):
            if n in B_NAMES:
                lo[j], hi[j] = self.b_interval[0] * nom[j], self.b_interval[1] * nom[j]
        return lo, hi

    def extra_initial_state(self, vehicle: VehicleParams) -> np.ndarray:
        nom = self.nominal_parameters(vehicle)
        factors = dict(self.initial)
        return np.array([factors.get(n, 1.0) * nom[j] for j, n in enumerate(PARAMETER_NAMES)])

    def diagnostic_names(self) -> tuple[str, ...]:
        return L.DIAG_NAMES[: L.D_TILTLIM + 1]

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[L.C_K : L.C_K + 12] = self.gains.as_array()
        C[E_GAMMA : E_GAMMA + NPAR] = self.adaptation_gains(vehicle)
        lo, hi = self.bounds(vehicle)
        C[E_LO : E_LO + NPAR] = lo
        C[E_HI : E_HI + NPAR] = hi
        width = np.where(hi - lo < 1e299, hi - lo, 0.0)
        C[E_DELTA : E_DELTA + NPAR] = self.boundary_layer * width

    def composite_lyapunov(
        self, result: Any, vehicle: VehicleParams, *, channels: tuple[str, ...] = ("roll",)
    ) -> np.ndarray:
        """``V = (e1^2 + e2^2)/2 + sum theta_tilde^2 / (2 gamma)`` along a run, per the channels.

        Needs the *true* vehicle (the controller does not know it).
        ``channels`` among roll, pitch, yaw, z, x, y.
        """
        spec = {
            "roll": ("phi", (0, 1, 2), 0),
            "pitch": ("theta", (3, 4, 5), 2),
            "yaw": ("psi", (6, 7), 4),
            "z": ("z", (8,), 6),
            "x": ("x", (9,), 8),
            "y": ("y", (10,), 10),
        }
        k = self.gains.as_array()
        theta = true_parameters(vehicle)
        gam = self.adaptation_gains(vehicle if self.nominal is None else self.nominal)
        est = result.controller_states[:, L.NXC_FILTER : L.NXC_FILTER + NPAR]
        V = np.zeros(result.t.size)
        for ch in channels:
            axis, idx, ki = spec[ch]
            e1 = result.tracking_error(axis)
            rate = {"phi": "phi_d_dot", "theta": "theta_d_dot"}.get(axis)
            d_rate = result.diagnostics[rate] if rate else result.ref(f"{axis}_d_dot")
            e2 = d_rate + k[ki] * e1 - result.state(f"{axis}_dot")
            V += 0.5 * (e1**2 + e2**2)
            for j in idx:
                V += (theta[j] - est[:, j]) ** 2 / (2.0 * gam[j])
        return V
