"""Proposition 1 of the paper (section 6) along recorded BLF runs, recomputed in the test.

The proposition and its proof: with ``V2 = sum_i [1/2 log(kb_i^2 / (kb_i^2 - e_i^2))
+ 1/2 z_i^2]`` (eqs. 35 and 41; ``e_i = x_{2i-1} - y_d`` the tracking error,
``z_i = x_{2i} - alpha_i`` with ``alpha_i = -k_{2i-1} (kb_i^2 - e_i^2) e_i + y_d'``,
eq. 38) and ``V2' <= 0`` (eq. 44), ``V2(t) <= V2(0)``; each barrier term is at most
``V2(0)``, so, taking the exponential,

    |e_i(t)| <= kb_i sqrt(1 - exp(-2 V2(0)))          (eq. 47)
    ||z(t)|| <= sqrt(2 V2(0))                         (eq. 46)

(the proof's last line writes ``sqrt(V2(0))``; ``1/2 sum z_i^2 <= V2(0)`` gives
``sqrt(2 V2(0))``, as eq. 46 states). With an asymmetric barrier ``kb_i`` is the
upper bound for ``e_i >= 0`` and minus the lower one for ``e_i < 0``, so both sides
scale alike.

Here V2(0), the bound and every error are recomputed from the *recorded* states,
the reference written in closed form in the test and the barrier values: nothing
is read from the controller but its record. The proposition is a theorem for the
subsystems whose ``V2' <= 0`` is exact (docs/blf.md): attitude with the reference's
exact derivatives (``attitude_source = "reference"``: x and y open, not in V2) and
altitude at level attitude. The zero-order hold of the input adds a term of order
dt to ``V2'``; the runs below start far from it (``V2`` strictly falls at the first
steps) and the check of ``V2(t) <= V2(0)`` is exact.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadblf.control import BLF, OuterLoopSettings
from quadblf.control.blf import BLFGains
from quadblf.model.constraints import Constraints, prop1_bound
from quadblf.references import AttitudeTrajectory, Hover
from quadblf.results.status import Status
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate

GAINS = BLFGains()  # the paper's: k1 = k3 = k5 = 0.1, k7 = 1, even gains 10
K = {
    "phi": (GAINS.k1, GAINS.k2),
    "theta": (GAINS.k3, GAINS.k4),
    "psi": (GAINS.k5, GAINS.k6),
    "z": (GAINS.k7, GAINS.k8),
}
STATE = {"phi": (0, 1), "theta": (2, 3), "psi": (4, 5), "z": (6, 7)}  # (x_{2i-1}, x_{2i})
REF = AttitudeTrajectory(
    position=(0.0, 0.0, 1.0),
    roll_amplitude=0.15,
    roll_omega=1.0,
    pitch_amplitude=0.1,
    pitch_omega=1.5,
)


def _desired(t: np.ndarray, ref: AttitudeTrajectory | Hover) -> dict[str, tuple]:
    """y_d and y_d' per axis, in closed form (z down, yaw held at 0)."""
    zero = np.zeros_like(t)
    out = {"psi": (zero, zero), "z": (zero + 1.0, zero)}
    if isinstance(ref, AttitudeTrajectory):
        a, w = ref.roll_amplitude, ref.roll_omega
        out["phi"] = (a * np.sin(w * t), a * w * np.cos(w * t))
        a, w = ref.pitch_amplitude, ref.pitch_omega
        out["theta"] = (a * np.sin(w * t), a * w * np.cos(w * t))
    else:
        out["phi"] = out["theta"] = (zero, zero)
    return out


def _recompute(res, ref, constraints: Constraints) -> dict:
    """e_i, z_i, V2 from the record; Proposition 1's bounds from V2(0)."""
    bounds = dict(zip(("phi", "theta", "psi", "z", "x", "y"), constraints.bounds(), strict=True))
    yd = _desired(res.t, ref)
    V2 = np.zeros(res.t.size)
    z_sq = np.zeros(res.t.size)
    e = {}
    for axis, (i1, i2) in STATE.items():
        lo, hi = bounds[axis]
        k1, _ = K[axis]
        e1 = res.x[:, i1] - yd[axis][0]
        kb = np.where(e1 >= 0.0, hi, -lo)
        assert np.all(e1**2 < kb**2), axis  # inside the barrier at every sample
        alpha = -k1 * (kb**2 - e1**2) * e1 + yd[axis][1]
        z = res.x[:, i2] - alpha
        V2 += 0.5 * np.log(kb**2 / (kb**2 - e1**2)) + 0.5 * z**2
        z_sq += z**2
        e[axis] = e1
    v20 = float(V2[0])
    factor = math.sqrt(-math.expm1(-2.0 * v20))  # sqrt(1 - exp(-2 V2(0)))
    return {
        "V2": V2,
        "V2_0": v20,
        "factor": factor,
        "e": e,
        "z_norm": np.sqrt(z_sq),
        "bounds": {a: (bounds[a][0] * factor, bounds[a][1] * factor) for a in STATE},
    }


def _check_proposition(res, ref, constraints: Constraints) -> dict:
    assert res.status is Status.COMPLETED
    p = _recompute(res, ref, constraints)
    # the record's V2 is the one of the proof (the controller's own diagnostic agrees)
    np.testing.assert_allclose(p["V2"], res.diagnostics["V2"], rtol=1e-9, atol=1e-15)
    # V2 never rises above V2(0), so neither can any error rise above its bound (eq. 47)
    assert np.max(p["V2"]) == p["V2_0"]
    for axis, (lo, hi) in p["bounds"].items():
        assert np.min(p["e"][axis]) >= lo and np.max(p["e"][axis]) <= hi, (axis, lo, hi)
    assert np.max(p["z_norm"]) <= math.sqrt(2.0 * p["V2_0"])  # eq. 46
    # the package's prop1_bound gives the same numbers
    pkg = prop1_bound(res, constraints)
    assert pkg["V2_0"] == pytest.approx(p["V2_0"], rel=1e-12)
    for axis, (lo, hi) in p["bounds"].items():
        assert pkg[axis]["bound"] == pytest.approx([lo, hi], rel=1e-12), axis
        assert pkg[axis]["holds"] is True
    return p


def _start(rng: np.random.Generator, eps: np.ndarray, frac: float, rate: float) -> np.ndarray:
    x0 = np.zeros(12)
    x0[6] = 1.0
    x0[[0, 2, 4]] = rng.uniform(-frac, frac, 3) * eps
    x0[[1, 3, 5]] = rng.uniform(-rate, rate, 3)
    return x0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_attitude_errors_stay_inside_the_bound_of_v2_0(seed):
    """Attitude subsystem from random admissible starts (|e(0)| up to 0.9 eps, rates up to
    0.3 rad/s): V2(0) is 0.96, 1.58, 1.33 for these seeds, the bound 0.92 to 0.98 eps, and
    on some axis the error reaches more than half of its bound (0.90, 0.83, 0.59), so
    the bound is not vacuous."""
    rng = np.random.default_rng(seed)
    cons = Constraints()
    x0 = _start(rng, np.array([math.pi / 10, math.pi / 10, math.pi]), 0.9, 0.3)
    ctrl = BLF(gains=GAINS, constraints=cons, outer=OuterLoopSettings(attitude_source="reference"))
    res = simulate(ctrl, REF, x0=x0, settings=SimSettings(duration=10.0))
    p = _check_proposition(res, REF, cons)
    assert p["factor"] < 0.99  # the bound says more than |e| < eps
    reach = max(np.max(np.abs(p["e"][a])) / p["bounds"][a][1] for a in ("phi", "theta", "psi"))
    assert reach > 0.5


def test_a_tight_start_comes_close_to_its_bound():
    """A start with a small roll error whose rate points outwards: V2(0) is nearly all
    the rate's 1/2 z^2, the error grows to a sizeable part of eq. (47)'s bound (so the
    bound is not vacuous here) and stays below it."""
    cons = Constraints()
    x0 = np.zeros(12)
    x0[6] = 1.0
    x0[0], x0[1] = 0.02, 0.6  # roll error 0.02 rad, moving away at 0.6 rad/s
    ref = AttitudeTrajectory(position=(0.0, 0.0, 1.0), roll_amplitude=0.0, pitch_amplitude=0.0)
    ctrl = BLF(gains=GAINS, constraints=cons, outer=OuterLoopSettings(attitude_source="reference"))
    res = simulate(ctrl, ref, x0=x0, settings=SimSettings(duration=5.0))
    p = _check_proposition(res, ref, cons)
    lo, hi = p["bounds"]["phi"]
    peak = float(np.max(p["e"]["phi"]))
    assert peak > 2.0 * x0[0]  # it did move outwards
    assert peak > 0.25 * hi, (peak, hi)  # the bound is within a factor 4 of what happens


def test_asymmetric_barriers_scale_both_sides_alike():
    """Tee-Ge-Tay's asymmetric barrier: kb is the upper bound above 0, minus the lower one
    below; errors of both signs, each side under its own scaled bound."""
    cons = Constraints(phi=(-0.15, 0.4), theta=(-0.3, 0.12), psi=(-1.0, 2.0), z=(-2.0, 3.0))
    x0 = np.zeros(12)
    x0[6] = 1.0 + 1.5  # z error +1.5 of +3
    x0[0], x0[1] = -0.1, -0.2  # roll error towards its near (lower) barrier
    x0[2], x0[3] = 0.08, 0.2  # pitch towards its near (upper) barrier
    x0[4] = -0.5
    ctrl = BLF(gains=GAINS, constraints=cons, outer=OuterLoopSettings(attitude_source="reference"))
    res = simulate(ctrl, REF, x0=x0, settings=SimSettings(duration=10.0))
    p = _check_proposition(res, REF, cons)
    assert np.min(p["e"]["phi"]) < 0 < np.max(p["e"]["phi"])  # both sides were visited


@pytest.mark.parametrize("z0, vz0", [(-1.5, 0.5), (0.3, -1.0), (3.5, 2.0)])
def test_altitude_errors_stay_inside_the_bound_of_v2_0(z0, vz0):
    """Altitude alone (level attitude, hover at z_d = 1 m, eps = 3 m)."""
    cons = Constraints()
    x0 = np.zeros(12)
    x0[6], x0[7] = z0, vz0
    ref = Hover(position=(0.0, 0.0, 1.0))
    res = simulate(
        BLF(gains=GAINS, constraints=cons), ref, x0=x0, settings=SimSettings(duration=8.0)
    )
    assert np.all(res.state("phi") == 0.0)
    _check_proposition(res, ref, cons)
