#!/usr/bin/env python3
"""Vectorisation options for the batch kernel, measured (not a test).

Issue 6 names three ways to get SIMD across drones with numba: structure-of-
arrays stages whose trig loops the compiler vectorises, a vectorisable sin/cos
accurate to <= 2 ulp, or another compiler. This script measures what decides
between them on this machine:

1. **trig**: glibc's scalar ``sin``/``cos`` (what ``math.sin`` compiles to) against a
   branch-free fdlibm-style ``sincos`` written in numba (Cody-Waite reduction,
   fdlibm kernels) that LLVM vectorises, with AVX2 (numba's default here) and
   AVX-512 (``NUMBA_CPU_FEATURES`` with ``-prefer-256-bit``), and NumPy's own
   SIMD ``np.sin``: time per element, max error in ulp (against mpmath), and
   how often the result differs from glibc's;
2. **sensitivity**: how far a 1-ulp change (of the plant mass, no code change)
   moves quadblf's paper runs: in the chaotic ones, only bit-identical
   arithmetic reproduces a published result;
3. **ceiling kernels**: the 12-state model of eq. (4) with a PD controller
   (the issue's reference rows), RK4 at 1 kHz, 30 s, written as (a) one drone
   at a time under ``prange`` with glibc trig, (b) structure-of-arrays blocks
   with glibc trig in their own loops, (c) blocks with the vectorised sincos,
   (d) (c) with AVX-512; drone-steps per second with 1 and 2 threads;
4. **trig ablation**: quadblf's own batch (backstepping, paper scenario,
   metrics only) as installed, and a temporary copy of the package whose
   plant and control-law ``math.sin``/``cos``/``asin`` calls are replaced by
   short Taylor polynomials (a few multiply-adds each, the cost of any
   vectorisable trig called from per-drone code): how much of the batch time
   trig is, and the most any faster trig alone could give.

``--json`` prints one JSON line (with a ``markdown`` list) for ``suite.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numba
import numpy as np

NB = 64  # drones per SoA block

# fdlibm constants (FreeBSD msun e_rem_pio2.c, k_sin.c, k_cos.c)
INVPIO2 = 6.36619772367581382433e-01
PIO2_1 = 1.57079632673412561417e00
PIO2_1T = 6.07710050650619224932e-11
PIO2_2 = 6.07710050630396597660e-11
PIO2_2T = 2.02226624879595063154e-21
PIO2_3 = 2.02226624871116645580e-21
PIO2_3T = 8.47842766036889956997e-32
S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

jit = numba.njit(error_model="numpy", cache=False)


@numba.njit(error_model="numpy", inline="always")
def vsincos(x: float) -> tuple:
    """sin(x), cos(x) for |x| < 2^20 pi/2 without branches (fdlibm kernels, <= 1.5 ulp)."""
    fn = math.floor(x * INVPIO2 + 0.5)
    r = x - fn * PIO2_1
    t = r
    w = fn * PIO2_2
    r = t - w
    w = fn * PIO2_2T - ((t - r) - w)
    t = r
    w = fn * PIO2_3
    r = t - w
    w = fn * PIO2_3T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    z = y0 * y0
    ww = z * z
    rr = S2 + z * (S3 + z * S4) + z * ww * (S5 + z * S6)
    v = z * y0
    s = y0 - ((z * (0.5 * y1 - v * rr) - y1) - v * S1)
    rc = z * (C1 + z * (C2 + z * C3)) + ww * ww * (C4 + z * (C5 + z * C6))
    hz = 0.5 * z
    w2 = 1.0 - hz
    c = w2 + (((1.0 - w2) - hz) + (z * rc - y0 * y1))
    h = fn * 0.5
    odd = h != math.floor(h)
    q4 = fn * 0.25
    f4 = q4 - math.floor(q4)
    ss = c if odd else s
    cc = s if odd else c
    if f4 >= 0.5:
        ss = -ss
    if f4 == 0.25 or f4 == 0.5:
        cc = -cc
    return ss, cc


@jit
def trig_libm(x, s, c):
    for i in range(x.size):
        s[i] = math.sin(x[i])
        c[i] = math.cos(x[i])


@jit
def trig_vec(x, s, c):
    for i in range(x.size):
        s[i], c[i] = vsincos(x[i])


# ---------------------------------------------------------------------------
# the ceiling model: eq. (4) + PD, paper reference, RK4
# ---------------------------------------------------------------------------
M, IX, IY, IZ, G = 0.063, 58.2857e-6, 71.9614e-6, 1.0e-4, 9.81
KP, KD, KPA, KDA = 2.0, 2.5, 400.0, 40.0


@numba.njit(error_model="numpy", inline="always")
def _pd(t, x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, cphi, cth):
    if t < 3.0:
        xd, vxd, yd, vyd = 0.0, 0.0, 0.0, 0.0
    else:
        xd = 0.5 * math.sin(0.1 * t)
        vxd = 0.05 * math.cos(0.1 * t)
        yd = xd + 0.5
        vyd = vxd
    ax = KP * (xd - x8) + KD * (vxd - x9)
    ay = KP * (yd - x10) + KD * (vyd - x11)
    az = KP * (1.0 - x6) + KD * (0.0 - x7)
    u1 = M * (G - az) / (cphi * cth)
    phid = -ay / G
    thd = ax / G
    u2 = IX * (KPA * (phid - x0) - KDA * x1)
    u3 = IY * (KPA * (thd - x2) - KDA * x3)
    u4 = IZ * (KPA * (0.0 - x4) - KDA * x5)
    return u1, u2, u3, u4


@numba.njit(error_model="numpy", inline="always")
def _f(x, cphi, sphi, cth, sth, cpsi, spsi, u1, u2, u3, u4):
    return (
        x[1],
        ((IY - IZ) * x[3] * x[5] + u2) / IX,
        x[3],
        ((IZ - IX) * x[1] * x[5] + u3) / IY,
        x[5],
        ((IX - IY) * x[3] * x[1] + u4) / IZ,
        x[7],
        G - cphi * cth * u1 / M,
        x[9],
        (cphi * sth * cpsi + sphi * spsi) * u1 / M,
        x[11],
        (cphi * sth * spsi - sphi * cpsi) * u1 / M,
    )


@numba.njit(error_model="numpy", parallel=True)
def scalar_prange(n, steps, dt, out):
    for d in numba.prange(n):
        x = np.zeros(12)
        xt = np.zeros(12)
        k = np.zeros((4, 12))
        for step in range(steps):
            t = step * dt
            u1, u2, u3, u4 = _pd(
                t, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
                math.cos(x[0]), math.cos(x[2]),
            )  # fmt: skip
            for s in range(4):
                a = 0.0 if s == 0 else (0.5 * dt if s < 3 else dt)
                for i in range(12):
                    xt[i] = x[i] + a * k[s - 1, i] if s > 0 else x[i]
                f = _f(
                    xt, math.cos(xt[0]), math.sin(xt[0]), math.cos(xt[2]), math.sin(xt[2]),
                    math.cos(xt[4]), math.sin(xt[4]), u1, u2, u3, u4,
                )  # fmt: skip
                for i in range(12):
                    k[s, i] = f[i]
            for i in range(12):
                x[i] += dt / 6.0 * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
        out[d] = x[8]


def make_soa(vector_trig: bool):
    @numba.njit(error_model="numpy", parallel=True)
    def soa(n, steps, dt, out):
        nblocks = (n + NB - 1) // NB
        for b in numba.prange(nblocks):
            X = np.zeros((12, NB))
            XT = np.zeros((12, NB))
            K = np.zeros((4, 12, NB))
            U = np.zeros((4, NB))
            TR = np.zeros((6, NB))
            for step in range(steps):
                t = step * dt
                for j in range(NB):
                    if vector_trig:
                        _, c0 = vsincos(X[0, j])
                        _, c2 = vsincos(X[2, j])
                    else:
                        c0 = math.cos(X[0, j])
                        c2 = math.cos(X[2, j])
                    TR[0, j] = c0
                    TR[2, j] = c2
                for j in range(NB):
                    u1, u2, u3, u4 = _pd(
                        t, X[0, j], X[1, j], X[2, j], X[3, j], X[4, j], X[5, j], X[6, j],
                        X[7, j], X[8, j], X[9, j], X[10, j], X[11, j], TR[0, j], TR[2, j],
                    )  # fmt: skip
                    U[0, j] = u1
                    U[1, j] = u2
                    U[2, j] = u3
                    U[3, j] = u4
                for s in range(4):
                    a = 0.0 if s == 0 else (0.5 * dt if s < 3 else dt)
                    for i in range(12):
                        for j in range(NB):
                            XT[i, j] = X[i, j] + a * K[s - 1, i, j] if s > 0 else X[i, j]
                    for j in range(NB):  # trig stage
                        if vector_trig:
                            s0, c0 = vsincos(XT[0, j])
                            s2, c2 = vsincos(XT[2, j])
                            s4, c4 = vsincos(XT[4, j])
                        else:
                            s0, c0 = math.sin(XT[0, j]), math.cos(XT[0, j])
                            s2, c2 = math.sin(XT[2, j]), math.cos(XT[2, j])
                            s4, c4 = math.sin(XT[4, j]), math.cos(XT[4, j])
                        TR[0, j] = c0
                        TR[1, j] = s0
                        TR[2, j] = c2
                        TR[3, j] = s2
                        TR[4, j] = c4
                        TR[5, j] = s4
                    for j in range(NB):  # arithmetic stage
                        cphi, sphi, cth, sth = TR[0, j], TR[1, j], TR[2, j], TR[3, j]
                        cpsi, spsi = TR[4, j], TR[5, j]
                        u1 = U[0, j]
                        K[s, 0, j] = XT[1, j]
                        K[s, 1, j] = ((IY - IZ) * XT[3, j] * XT[5, j] + U[1, j]) / IX
                        K[s, 2, j] = XT[3, j]
                        K[s, 3, j] = ((IZ - IX) * XT[1, j] * XT[5, j] + U[2, j]) / IY
                        K[s, 4, j] = XT[5, j]
                        K[s, 5, j] = ((IX - IY) * XT[3, j] * XT[1, j] + U[3, j]) / IZ
                        K[s, 6, j] = XT[7, j]
                        K[s, 7, j] = G - cphi * cth * u1 / M
                        K[s, 8, j] = XT[9, j]
                        K[s, 9, j] = (cphi * sth * cpsi + sphi * spsi) * u1 / M
                        K[s, 10, j] = XT[11, j]
                        K[s, 11, j] = (cphi * sth * spsi - sphi * cpsi) * u1 / M
                for i in range(12):
                    for j in range(NB):
                        X[i, j] += (
                            dt
                            / 6.0
                            * (K[0, i, j] + 2.0 * K[1, i, j] + 2.0 * K[2, i, j] + K[3, i, j])
                        )
            for j in range(NB):
                d = b * NB + j
                if d < n:
                    out[d] = X[8, j]

    return soa


def time_kernel(fn, n, steps, threads):
    numba.set_num_threads(threads)
    out = np.zeros(n)
    fn(min(n, NB), 10, 1e-3, out[: min(n, NB)])  # compile
    tic = time.perf_counter()
    fn(n, steps, 1e-3, out)
    wall = time.perf_counter() - tic
    return n * steps / wall, out


def ulp_stats(vals, ref_fn, xs):
    import mpmath

    mpmath.mp.prec = 120
    worst = 0.0
    for v, x in zip(vals, xs, strict=True):
        ex = ref_fn(mpmath.mpf(float(x)))
        worst = max(worst, float(abs(mpmath.mpf(float(v)) - ex) / math.ulp(float(ex))))
    return worst


def trig_numbers():
    rng = np.random.default_rng(0)
    res = {}
    for lo_hi in (0.3, 3.0):
        x = rng.uniform(-lo_hi, lo_hi, 4096)
        s0, c0 = np.empty_like(x), np.empty_like(x)
        s1, c1 = np.empty_like(x), np.empty_like(x)
        trig_libm(x, s0, c0)
        trig_vec(x, s1, c1)
        row = {}
        for name, f, a in (("libm", trig_libm, (s0, c0)), ("vector", trig_vec, (s1, c1))):
            reps = 2000
            tic = time.perf_counter()
            for _ in range(reps):
                f(x, *a)
            row[f"{name}_ns_per_sincos"] = (time.perf_counter() - tic) / reps / x.size * 1e9
        tic = time.perf_counter()
        for _ in range(500):
            ns, nc = np.sin(x), np.cos(x)
        row["numpy_ns_per_sincos"] = (time.perf_counter() - tic) / 500 / x.size * 1e9
        sub = x[:1500]
        row["libm_max_ulp"] = max(
            ulp_stats(s0[:1500], _mp("sin"), sub), ulp_stats(c0[:1500], _mp("cos"), sub)
        )
        row["vector_max_ulp"] = max(
            ulp_stats(s1[:1500], _mp("sin"), sub), ulp_stats(c1[:1500], _mp("cos"), sub)
        )
        row["numpy_max_ulp"] = max(
            ulp_stats(ns[:1500], _mp("sin"), sub), ulp_stats(nc[:1500], _mp("cos"), sub)
        )
        row["vector_differs_from_libm"] = float(np.mean((s1 != s0) | (c1 != c0)))
        row["numpy_differs_from_libm"] = float(np.mean((ns != s0) | (nc != c0)))
        res[f"|x| < {lo_hi}"] = row
    return res


def _mp(name):
    import mpmath

    return getattr(mpmath, name)


@jit
def _trig_floor_loop(ang, att, wt, n):
    """The glibc calls of one backstepping paper-scenario step, n times.

    Plant: sin and cos of phi, theta, psi at each of the 4 RK4 stages (12 pairs);
    law: cos(phi) cos(theta), sin(max_tilt), sin/cos(psi_d), two asin, cos(phi_c);
    reference: sin/cos(w t).
    """
    acc = 0.0
    m = ang.shape[0]
    for k in range(n):
        i = k % m
        phi, th, psi = ang[i, 0], ang[i, 1], ang[i, 2]
        for s in range(4):
            e = s * 1e-7
            acc += math.sin(phi + e) + math.cos(phi + e) + math.sin(th + e) + math.cos(th + e)
            acc += math.sin(psi + e) + math.cos(psi + e)
        acc += math.cos(phi) * math.cos(th) + math.sin(1.0471975511965976 + acc * 1e-300)
        acc += math.sin(psi * 1e-3) + math.cos(psi * 1e-3)
        acc += math.asin(att[i, 0]) + math.asin(att[i, 1]) + math.cos(att[i, 0])
        acc += math.sin(wt[i]) + math.cos(wt[i])
    return acc


def trig_floor():
    """ns per step spent in glibc by the backstepping paper run, and the implied ceiling."""
    from quadblf import Backstepping, simulate

    r = simulate(Backstepping())  # realistic arguments: the paper run's own angles
    ang = np.ascontiguousarray(r.x[:, [0, 2, 4]])
    att = np.ascontiguousarray(np.column_stack([r.diagnostics["phi_c"], r.diagnostics["theta_c"]]))
    wt = 0.1 * r.t
    n = ang.shape[0]
    _trig_floor_loop(ang, att, wt, 10)
    tic = time.perf_counter()
    _trig_floor_loop(ang, att, wt, n)
    ns = (time.perf_counter() - tic) / n * 1e9
    cores = numba.config.NUMBA_NUM_THREADS
    return {"ns_per_step": ns, "ceiling_drone_steps_per_s": cores / (ns * 1e-9), "cores": cores}


def sensitivity():
    from dataclasses import replace

    from quadblf import BLF, MAMBO, Adaptive, Backstepping, PlantSettings, simulate

    ulp_m = replace(MAMBO, m=math.nextafter(MAMBO.m, 1.0))
    cases = {
        "backstepping": (Backstepping, {}),
        "BLF": (BLF, {}),
        "BLF, motor lag 10 ms": (BLF, {"plant": PlantSettings(motor_time_constant=0.01)}),
        "adaptive (paper gains), rigid body": (
            Adaptive,
            {"plant": PlantSettings(model="rigid_body")},
        ),
        "adaptive (paper gains), motor lag 10 ms": (
            Adaptive,
            {"plant": PlantSettings(motor_time_constant=0.01)},
        ),  # fmt: skip
    }
    out = {}
    for name, (cls, kw) in cases.items():
        a = simulate(cls(nominal=MAMBO), **kw)
        b = simulate(cls(nominal=MAMBO), vehicle=ulp_m, **kw)
        n = min(a.t.size, b.t.size)
        dev = float(np.max(np.abs(a.x[:n] - b.x[:n])) / np.max(np.abs(a.x[:n])))
        out[name] = {"deviation": dev, "t_end": [a.t_end, b.t_end], "status": a.status.value}
    return out


_POLY = """
from numba import njit


@njit(inline="always", cache=True)
def _psin(x):
    x2 = x * x
    return x * (1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 / 362880.0))))


@njit(inline="always", cache=True)
def _pcos(x):
    x2 = x * x
    return 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40320.0))))


@njit(inline="always", cache=True)
def _pasin(x):
    x2 = x * x
    return x * (1.0 + x2 * (1.0 / 6.0 + x2 * (3.0 / 40.0 + x2 * (15.0 / 336.0))))
"""

_ABLATION_CHILD = """
import json, sys, time
from quadblf import Backstepping, SimSettings
from quadblf.sim.batch import Run, simulate_batch
n, steps, threads = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
settings = SimSettings(duration=steps * 1e-3)
simulate_batch([Run(Backstepping())] * 2, settings=SimSettings(duration=0.01))
best = 0.0
for _ in range(3):
    tic = time.perf_counter()
    out = simulate_batch([Run(Backstepping())] * n, settings=settings, threads=threads)
    best = max(best, n * steps / (time.perf_counter() - tic))
assert out.success.all()
import quadblf
print(json.dumps({"rate": best, "rmse": out.rmse[0].tolist(), "package": quadblf.__file__}))
"""


def _poly_copy(dest):
    """A copy of the installed quadblf whose plant/law trig is a short polynomial."""
    import re
    import shutil
    from pathlib import Path

    import quadblf

    src = Path(quadblf.__file__).parent
    pkg = Path(dest) / "quadblf"
    shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "_polytrig.py").write_text(_POLY)
    for f in [pkg / "dynamics.py", *sorted((pkg / "control").glob("*.py"))]:
        text = f.read_text()
        new = re.sub(r"math\.(sin|cos|asin)\(", r"_p\1(", text)
        if new != text:
            head = "from quadblf._polytrig import _pasin, _pcos, _psin  # noqa\n"
            new = new.replace("\nimport math\n", "\nimport math\n" + head, 1)
            f.write_text(new)
    return pkg


def trig_ablation(steps, n):
    """Batch throughput with glibc trig and with polynomial trig, each in a fresh process."""
    import tempfile

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        poly = os.path.join(tmp, "poly")  # not the children's cwd, which is on their sys.path
        _poly_copy(poly)
        variants = {
            "glibc": dict(os.environ),
            "polynomial": {**os.environ, "PYTHONPATH": poly, "NUMBA_CACHE_DIR": tmp + "/cache"},
        }
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            for name, env in variants.items():
                proc = subprocess.run(
                    [sys.executable, "-c", _ABLATION_CHILD, str(n), str(steps), str(threads)],
                    env=env, capture_output=True, text=True, timeout=3600, cwd=tmp,
                )  # fmt: skip
                if proc.returncode != 0:
                    raise RuntimeError(f"trig ablation ({name}) failed: {proc.stderr[-400:]}")
                rows[f"{name}, {threads} thread(s)"] = json.loads(proc.stdout.splitlines()[-1])
    return rows


def ceiling(steps, n, avx512_only=False):
    rows = {}
    kernels = {"SoA blocks, vectorised sincos": make_soa(True)}
    if not avx512_only:
        kernels = {
            "one drone at a time (prange), glibc trig": scalar_prange,
            "SoA blocks, glibc trig": make_soa(False),
            **kernels,
        }
    for name, fn in kernels.items():
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            rate, out = time_kernel(fn, n, steps, threads)
            # every form integrates the same (stable) closed loop: same end state to ~1e-12
            xd = 0.5 * math.sin(0.1 * steps * 1e-3) if steps > 3000 else 0.0
            assert np.all(np.isfinite(out)) and np.all(np.abs(out - xd) < 0.2), name
            rows[f"{name}, {threads} thread(s)"] = rate
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--drones", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--avx512-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.avx512_child:
        res = {"trig": trig_numbers(), "ceiling": ceiling(args.steps, args.drones, True)}
        print(json.dumps(res))
        return 0
    res = {"trig_avx2": trig_numbers(), "sensitivity": sensitivity(), "trig_floor": trig_floor()}
    res["ceiling"] = ceiling(args.steps, args.drones)
    res["trig_ablation"] = trig_ablation(args.steps, 400)
    import llvmlite.binding as ll

    feats = ll.get_host_cpu_features().flatten()
    if "+avx512f" in feats:
        env = {**os.environ, "NUMBA_CPU_FEATURES": feats + ",-prefer-256-bit"}
        proc = subprocess.run(
            [sys.executable, __file__, "--avx512-child", "--steps", str(args.steps),
             "--drones", str(args.drones)],
            env=env, capture_output=True, text=True, timeout=3600,
        )  # fmt: skip
        if proc.returncode == 0:
            child = json.loads(proc.stdout.strip().splitlines()[-1])
            res["trig_avx512"] = child["trig"]
            for k, v in child["ceiling"].items():
                if not k.startswith("_"):
                    res["ceiling"][k.replace("vectorised sincos", "vectorised sincos, AVX-512")] = v
    res["markdown"] = markdown(res)
    if args.json:
        print(json.dumps(res))
    else:
        print("\n".join(res["markdown"]))
    return 0


def _trig_row(rng, path, ns, ulp, differs):
    diff = "-" if differs is None else f"{100 * differs:.1f} %"
    rng = rng.replace("|", "\\|")
    return f"| {rng} | {path} | {ns:.2f} | {ulp:.3f} | {diff} |"


def markdown(res):
    md = ["**Trig** (ns per sin+cos pair over 4096 arguments; max error in ulp on 1500):", ""]
    md += ["| arguments | path | ns | max ulp | differs from glibc |"]
    md += ["| --- | --- | ---: | ---: | ---: |"]
    for width, key in (("AVX2", "trig_avx2"), ("AVX-512", "trig_avx512")):
        for rng, r in res.get(key, {}).items():
            if width == "AVX2":
                md.append(
                    _trig_row(rng, "glibc sin/cos (scalar)", r["libm_ns_per_sincos"],
                              r["libm_max_ulp"], None)
                )  # fmt: skip
                md.append(
                    _trig_row(rng, "NumPy np.sin/np.cos", r["numpy_ns_per_sincos"],
                              r["numpy_max_ulp"], r["numpy_differs_from_libm"])
                )  # fmt: skip
            md.append(
                _trig_row(rng, f"fdlibm-style sincos, numba, {width}", r["vector_ns_per_sincos"],
                          r["vector_max_ulp"], r["vector_differs_from_libm"])
            )  # fmt: skip
    tf = res.get("trig_floor")
    if tf:
        md += ["", f"**glibc time per backstepping step**: {tf['ns_per_step']:.0f} ns for the 13"]
        md += ["sin/cos pairs, 3 cos, 1 sin and 2 asin of one step of the paper run (its own"]
        md += [f"arguments): on {tf['cores']} cores no kernel calling glibc can exceed"]
        md += [f"{tf['ceiling_drone_steps_per_s']:.3g} drone-steps/s, whatever else it does."]
    md += ["", "**Sensitivity**: largest deviation of the 30-s paper run's state (relative to"]
    md += ["its largest value) when the plant mass changes by one ulp:", ""]
    md += ["| run | deviation |", "| --- | ---: |"]
    for name, v in res["sensitivity"].items():
        md.append(f"| {name} | {v['deviation']:.2e} |")
    md += ["", "**Ceiling kernels** (eq. 4 + PD, RK4, 30 s at 1 kHz; drone-steps per second):"]
    md += ["", "| kernel | drone-steps/s |", "| --- | ---: |"]
    for name, v in res["ceiling"].items():
        if not name.startswith("_"):
            md.append(f"| {name} | {v:.3g} |")
    ab = res.get("trig_ablation")
    if ab:
        md += ["", "**Trig ablation** (quadblf's batch, backstepping paper scenario, 400 runs;"]
        md += ["plant and law trig as glibc calls or as short polynomials):", ""]
        md += ["| trig | drone-steps/s | ns per step and thread | RMSE x of run 0 (m) |"]
        md += ["| --- | ---: | ---: | ---: |"]
        for name, v in ab.items():
            threads = int(name.split(", ")[1].split()[0])
            md.append(
                f"| {name} | {v['rate']:.3g} | {threads / v['rate'] * 1e9:.0f} "
                f"| {v['rmse'][4]:.6g} |"
            )
    return md


if __name__ == "__main__":
    sys.exit(main())
