"""The implemented classical backstepping laws against independent sympy derivations."""

import math

import numpy as np
import pytest
import sympy as sp

from quadblf.control import Backstepping, BacksteppingGains, OuterLoopSettings
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle

from .symbolic import classical_law

k1, k2 = sp.symbols("k1 k2", positive=True)
a, a_, b_, wr, m, g, cphi, cth, U1 = sp.symbols("a a_ b_ wr m g cphi cth U1", real=True)
ix, iy, iz, jr = sp.symbols("Ix Iy Iz Jr", positive=True)
dphi, dth, dpsi = sp.symbols("dphi dth dpsi", real=True)

# eq. (4) channel right-hand sides, written here from the paper's a_i, b_i definitions
CHANNELS = {
    "roll": ((iy - iz) / ix * dth * dpsi + (-jr / ix) * dth * wr, 1 / ix),
    "pitch": ((iz - ix) / iy * dphi * dpsi + (jr / iy) * dphi * wr, 1 / iy),
    "yaw": ((ix - iy) / iz * dth * dphi, 1 / iz),
    "z": (g, -cphi * cth / m),
    "x": (sp.Integer(0), U1 / m),
}

LAWS = {name: classical_law(F, G, k1, k2) for name, (F, G) in CHANNELS.items()}


def numeric(name, **values):
    expr, syms = LAWS[name]
    subs = {syms[k]: v for k, v in values.items() if k in syms}
    other = {
        "k1": k1,
        "k2": k2,
        "wr": wr,
        "m": m,
        "g": g,
        "cphi": cphi,
        "cth": cth,
        "U1": U1,
        "Ix": ix,
        "Iy": iy,
        "Iz": iz,
        "Jr": jr,
        "dphi": dphi,
        "dth": dth,
        "dpsi": dpsi,
    }
    subs.update({other[k]: v for k, v in values.items() if k in other})
    return float(expr.subs(subs))


def random_case(rng):
    # attitude gains as large as the paper's, position gains small enough to stay below the tilt limit
    gains = BacksteppingGains(
        **{
            f"k{i}": float(rng.uniform(0.5, 80.0) if i <= 6 else rng.uniform(0.3, 4.0))
            for i in range(1, 13)
        }
    )
    x = np.zeros(12)
    x[[0, 2]] = rng.uniform(-0.3, 0.3, 2)
    x[4] = rng.uniform(-1.0, 1.0)
    x[[1, 3, 5]] = rng.uniform(-2, 2, 3)
    x[[6, 8, 10]] = rng.uniform(-0.3, 0.3, 3) + [1.0, 0.3, 0.0]
    x[[7, 9, 11]] = rng.uniform(-0.3, 0.3, 3)
    xc = np.array(
        [rng.uniform(-0.2, 0.2), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1)]
    )
    return gains, x, xc, float(rng.uniform(0, 20)), float(rng.uniform(-500, 500))


def test_all_six_laws_match_the_derivation():
    rng = np.random.default_rng(7)
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.4, omega=0.8, yaw=0.2, yaw_rate=0.05)
    checked = 0
    for _ in range(150):
        gains, x, xc, t, w = random_case(rng)
        ctrl = Backstepping(gains=gains, outer=OuterLoopSettings(max_tilt=1.5))
        out = ctrl.evaluate(t, x, ref, xc=xc, omega_r=w, vehicle=MAMBO)
        d = out.diagnostics
        if d["tilt_limited"] or d["thrust_guard"]:
            continue
        checked += 1
        s = ref.evaluate(t)
        kk = gains.as_array()
        common = dict(
            Ix=MAMBO.Ix,
            Iy=MAMBO.Iy,
            Iz=MAMBO.Iz,
            Jr=MAMBO.Jr,
            m=MAMBO.m,
            g=MAMBO.g,
            wr=w,
            dphi=x[1],
            dth=x[3],
            dpsi=x[5],
            cphi=math.cos(x[0]),
            cth=math.cos(x[2]),
        )
        u2 = numeric(
            "roll",
            x1=x[0],
            x2=x[1],
            yd=d["phi_d"],
            dyd=d["phi_d_dot"],
            ddyd=d["phi_d_ddot"],
            k1=kk[0],
            k2=kk[1],
            **common,
        )
        u3 = numeric(
            "pitch",
            x1=x[2],
            x2=x[3],
            yd=d["theta_d"],
            dyd=d["theta_d_dot"],
            ddyd=d["theta_d_ddot"],
            k1=kk[2],
            k2=kk[3],
            **common,
        )
        u4 = numeric(
            "yaw",
            x1=x[4],
            x2=x[5],
            yd=s.yaw[0],
            dyd=s.yaw_rate[0],
            ddyd=s.yaw_acceleration[0],
            k1=kk[4],
            k2=kk[5],
            **common,
        )
        u1 = numeric(
            "z",
            x1=x[6],
            x2=x[7],
            yd=s.position[0, 2],
            dyd=s.velocity[0, 2],
            ddyd=s.acceleration[0, 2],
            k1=kk[6],
            k2=kk[7],
            **common,
        )
        assert out.u == pytest.approx([u1, u2, u3, u4], rel=1e-9, abs=1e-15)
        # x and y: the virtual inputs U_x, U_y recovered from the commanded angles (eq. 45)
        ux = numeric(
            "x",
            x1=x[8],
            x2=x[9],
            yd=s.position[0, 0],
            dyd=s.velocity[0, 0],
            ddyd=s.acceleration[0, 0],
            k1=kk[8],
            k2=kk[9],
            U1=out.u[0],
            m=MAMBO.m,
        )
        uy = numeric(
            "x",
            x1=x[10],
            x2=x[11],
            yd=s.position[0, 1],
            dyd=s.velocity[0, 1],
            ddyd=s.acceleration[0, 1],
            k1=kk[10],
            k2=kk[11],
            U1=out.u[0],
            m=MAMBO.m,
        )
        pc, tc, psi_d = d["phi_c"], d["theta_c"], s.yaw[0]
        ux_impl = math.cos(pc) * math.sin(tc) * math.cos(psi_d) + math.sin(pc) * math.sin(psi_d)
        uy_impl = math.cos(pc) * math.sin(tc) * math.sin(psi_d) - math.sin(pc) * math.cos(psi_d)
        assert (ux_impl, uy_impl) == pytest.approx((ux, uy), rel=1e-9, abs=1e-12)
    assert checked >= 100


def test_the_law_uses_the_nominal_model_not_the_plant():
    rng = np.random.default_rng(3)
    gains, x, xc, t, w = random_case(rng)
    ref = Circle()
    wrong = MAMBO.with_errors(m=0.3, Ix=0.2)
    u_true = Backstepping(gains=gains).evaluate(t, x, ref, xc=xc, omega_r=w).u
    u_nom = Backstepping(gains=gains, nominal=wrong).evaluate(t, x, ref, xc=xc, omega_r=w).u
    assert u_nom[0] == pytest.approx(1.3 * u_true[0])
    assert u_nom[1] == pytest.approx(1.2 * u_true[1], rel=1e-3)
