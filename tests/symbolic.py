"""Independent sympy derivations of the two-step backstepping laws.

For a channel ``x1' = x2, x2' = F + G u`` and a reference ``y_d(t)``, the
classical design (errors desired - actual) is re-derived here from the
Lyapunov function alone: ``u`` is the solution of ``V' = -k1 e1^2 - k2 e2^2``
with ``V = (e1^2 + e2^2)/2``. Nothing here imports the implementation.
"""

from __future__ import annotations

import sympy as sp

t = sp.Symbol("t", real=True)


def classical_law(F, G, k1, k2):
    """Return ``(u_expr, symbols)`` for ``x2' = F + G u``.

    ``symbols`` maps names (x1, x2, yd, dyd, ddyd, u) to the sympy symbols the
    expression uses; ``F`` and ``G`` may contain any other symbols.
    """
    x1f, x2f, ydf = sp.Function("x1")(t), sp.Function("x2")(t), sp.Function("yd")(t)
    u = sp.Symbol("u", real=True)
    e1 = ydf - x1f
    e2 = sp.diff(ydf, t) + k1 * e1 - x2f
    V = (e1**2 + e2**2) / 2
    Vdot = sp.diff(V, t)
    x1, x2, yd, dyd, ddyd = sp.symbols("x1 x2 yd dyd ddyd", real=True)
    subs = {
        sp.Derivative(x1f, t): x2,
        sp.Derivative(x2f, t): F + G * u,
        sp.Derivative(ydf, (t, 2)): ddyd,
    }
    Vdot = Vdot.subs(subs).subs(sp.Derivative(ydf, t), dyd).subs({x1f: x1, x2f: x2, ydf: yd})
    E1 = yd - x1
    E2 = dyd + k1 * E1 - x2
    target = -k1 * E1**2 - k2 * E2**2
    sol = sp.solve(sp.Eq(Vdot, target), u)
    assert len(sol) == 1
    u_expr = sp.simplify(sol[0])
    # the derivation's own check: with this u, V' is exactly -k1 e1^2 - k2 e2^2
    assert sp.simplify(Vdot.subs(u, u_expr) - target) == 0
    return u_expr, {"x1": x1, "x2": x2, "yd": yd, "dyd": dyd, "ddyd": ddyd, "u": u}


def adaptive_law(f0, regressors, k1, k2):
    """Adaptive two-step design for ``x2' = f0 + sum_j a_j phi_j + b w``.

    Unknowns ``a_j``, ``b`` are written ``a_hat_j + a_tilde_j``,
    ``b_hat + b_tilde``; ``V = (e1^2 + e2^2)/2 + sum a_tilde^2/(2 g_j) +
    b_tilde^2/(2 g_b)``. The updates are found by making the coefficient of
    every unknown ``tilde`` vanish in ``V'``, then ``w`` by
    ``V' = -k1 e1^2 - k2 e2^2``. Returns ``(w_expr, {name: update_expr}, symbols)``.
    """
    n = len(regressors)
    x1, x2, yd, dyd, ddyd = sp.symbols("x1 x2 yd dyd ddyd", real=True)
    w = sp.Symbol("w", real=True)
    ah = sp.symbols(f"ah0:{n}", real=True)
    at = sp.symbols(f"at0:{n}", real=True)
    ga = sp.symbols(f"ga0:{n}", positive=True)
    da = sp.symbols(f"da0:{n}", real=True)
    bh, bt, gb, db = sp.symbols("bh bt gb db", real=True)
    e1 = yd - x1
    e2 = dyd + k1 * e1 - x2
    x2dot = f0 + sum((ah[j] + at[j]) * regressors[j] for j in range(n)) + (bh + bt) * w
    e1dot = dyd - x2
    e2dot = ddyd + k1 * e1dot - x2dot
    # d/dt of a_tilde^2 / (2 g) is -a_tilde a_hat' / g (true parameters constant)
    Vdot = e1 * e1dot + e2 * e2dot - sum(at[j] * da[j] / ga[j] for j in range(n)) - bt * db / gb
    Vdot = sp.expand(Vdot)
    updates = {}
    for j in range(n):
        coeff = Vdot.coeff(at[j])
        updates[f"a{j}"] = sp.solve(sp.Eq(coeff, 0), da[j])[0]
    updates["b"] = sp.solve(sp.Eq(Vdot.coeff(bt), 0), db)[0]
    subs = {da[j]: updates[f"a{j}"] for j in range(n)}
    subs[db] = updates["b"]
    Vd = sp.expand(Vdot.subs(subs))
    # with the updates, no unknown remains in V'
    assert all(Vd.coeff(s) == 0 for s in (*at, bt))
    Vd = Vd.subs({s: 0 for s in (*at, bt)})
    target = -k1 * e1**2 - k2 * e2**2
    w_expr = sp.solve(sp.Eq(Vd, target), w)[0]
    assert sp.simplify(Vd.subs(w, w_expr) - target) == 0
    syms = {"x1": x1, "x2": x2, "yd": yd, "dyd": dyd, "ddyd": ddyd, "w": w, "bh": bh, "gb": gb}
    syms.update({f"ah{j}": ah[j] for j in range(n)})
    syms.update({f"ga{j}": ga[j] for j in range(n)})
    updates = {k: v.subs(w, sp.Symbol("w_applied", real=True)) for k, v in updates.items()}
    syms["w_applied"] = sp.Symbol("w_applied", real=True)
    return w_expr, updates, syms


def blf_law(F, G, k1, k2):
    """BLF two-step design for ``x2' = F + G u`` with barrier ``kb`` (errors actual - desired).

    ``V2 = 1/2 log(kb^2/(kb^2 - e1^2)) + e2^2/2`` with the virtual control
    ``alpha = -k1 (kb^2 - e1^2) e1 + y_d'`` of eq. (38), ``e2 = x2 - alpha``;
    ``u`` solves ``V2' = -k1 e1^2 - k2 e2^2``. Returns ``(u_expr, alpha, alpha_dot, symbols)``.
    """
    x1f, x2f, ydf = sp.Function("x1")(t), sp.Function("x2")(t), sp.Function("yd")(t)
    u = sp.Symbol("u", real=True)
    kb = sp.Symbol("kb", positive=True)
    e1 = x1f - ydf
    alpha = -k1 * (kb**2 - e1**2) * e1 + sp.diff(ydf, t)
    e2 = x2f - alpha
    V2 = sp.log(kb**2 / (kb**2 - e1**2)) / 2 + e2**2 / 2
    x1, x2, yd, dyd, ddyd = sp.symbols("x1 x2 yd dyd ddyd", real=True)

    def to_symbols(expr):
        expr = expr.subs(
            {
                sp.Derivative(x1f, t): x2,
                sp.Derivative(x2f, t): F + G * u,
                sp.Derivative(ydf, (t, 2)): ddyd,
            }
        )
        return expr.subs(sp.Derivative(ydf, t), dyd).subs({x1f: x1, x2f: x2, ydf: yd})

    Vdot = to_symbols(sp.diff(V2, t))
    alpha_dot = to_symbols(sp.diff(alpha, t))
    E1 = x1 - yd
    E2 = x2 - to_symbols(alpha)
    target = -k1 * E1**2 - k2 * E2**2
    sol = sp.solve(sp.Eq(Vdot, target), u)
    assert len(sol) == 1
    u_expr = sp.simplify(sol[0])
    assert sp.simplify(Vdot.subs(u, u_expr) - target) == 0
    syms = {"x1": x1, "x2": x2, "yd": yd, "dyd": dyd, "ddyd": ddyd, "kb": kb}
    return u_expr, to_symbols(alpha), alpha_dot, syms
