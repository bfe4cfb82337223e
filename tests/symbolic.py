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
