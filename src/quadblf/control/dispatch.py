"""The controller side of the simulator, written once for every controller.

The functions here call the law of *a* controller through two stand-in
globals, ``controller_law`` and ``controller_state_constraint``. They are
templates: :func:`controller_kernels` returns copies bound to one controller's
law and constraint hook (:mod:`quadblf._compile.specialize`), and the simulator's
loops are copied the same way (``quadblf.sim.single``, ``quadblf.sim.batch``).
The registry (:mod:`quadblf.control.registry`) keeps one set of copies per
registered controller.

Called unbound (the templates themselves), the stand-ins make every
command non-finite, so a run that somehow reached them would end with a
``non_finite`` status; no public entry point does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _layout as L
from .._compile.cache import compiled
from .._compile.jit import inline_kernel, kernel
from .._compile.specialize import instantiate, law_tag
from ..layout import diagnostics
from ..references import reference_kernel, reference_sampler, reference_tag
from .outer import filtered_attitude

__all__ = [
    "controller_eval",
    "controller_constrain",
    "controller_start",
    "controller_kernels",
    "Kernels",
    "no_constraint",
]


@kernel
def no_constraint(C: np.ndarray, xc: np.ndarray) -> int:
    """The state-constraint hook of controllers without one: moves nothing."""
    return 0


@kernel
def _unbound_law(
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
    for i in range(4):
        u_out[i] = np.nan
    return L.CODE_OK, -1, 0.0


controller_law = _unbound_law
controller_state_constraint = no_constraint


@inline_kernel
def controller_eval(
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
    """Evaluate the controller's law (see ``backstepping_eval`` for the arguments).

    At a sample (``at_sample``) the full law runs: ``u_out``, ``diag`` and the
    controller-state derivatives ``xcdot`` are written. Between samples (RK4
    stages, steps between controller samples) only ``xcdot`` is needed: a
    controller whose states depend on the plant (``C[C_NEEDS_PLANT]``, e.g.
    adaptive estimates, PID integrators) evaluates its law for them; for the
    others, only the command filter runs (if the controller has one), driven
    by the commanded attitude ``phi_c, theta_c`` held in ``diag`` as the last
    sample left it (the sampled implementation of the filter's input), and
    controllers without states need no evaluation at all.
    """
    if not at_sample and C[L.C_NEEDS_PLANT] == 0.0:
        if C[L.C_FILTER] != 0.0:
            filtered_attitude(C, xc, diag[diagnostics.phi_c], diag[diagnostics.theta_c], xcdot)
        return L.CODE_OK, -1, 0.0
    # ``not not``: a run-time bool, so that the law compiles once, not once for each literal
    # True (samples) and False (RK4 stages) its callers pass (numba specialises on literals)
    write = not not at_sample
    return controller_law(C, t, x, xc, r, wr, u_held, write, u_out, xcdot, diag)


@kernel
def controller_constrain(C: np.ndarray, xc: np.ndarray) -> int:
    """Apply the controller's state constraints after an integration step.

    Adaptive: the discrete-time part of the estimate projection; PID: the
    integrator clamp. Returns the number of states moved.
    """
    return controller_state_constraint(C, xc)


@kernel
def controller_start(
    C: np.ndarray,
    R: np.ndarray,
    x: np.ndarray,
    t0: float,
    xc: np.ndarray,
    r: np.ndarray,
    u: np.ndarray,
    xcdot: np.ndarray,
    diag: np.ndarray,
) -> tuple:
    """Initial controller state of a run (shared by single runs and batches).

    The command filter, for controllers that have one, starts at the first
    commanded roll and pitch with zero rates (no start-up transient); ``xc``
    holds the controller's own states on entry (after the filter's four) and
    the complete initial state on return. ``r``, ``u``, ``xcdot``, ``diag``
    are work space.

    Returns
    -------
    code, axis : int
        Of the law evaluated at the start: ``CODE_BARRIER`` and the axis if
        an error lies on or beyond its barrier.
    value : float
        That error.
    """
    reference_kernel(R, t0, r)
    filtered = C[L.C_FILTER] != 0.0
    if filtered:
        for i in range(L.NXC_FILTER):
            xc[i] = 0.0
    code, axis, value = 0, -1, 0.0
    # one call site, so that the law is compiled into this function once: with a
    # filter, the first evaluation gives the commanded attitude the filter starts at
    for k in range(2 if filtered else 1):
        for i in range(4):
            u[i] = 0.0
        for i in range(L.ND):
            diag[i] = 0.0
        code, axis, value = controller_eval(C, t0, x, xc, r, 0.0, u, True, u, xcdot, diag)
        if filtered and k == 0:
            xc[L.XC_PHI_F] = diag[diagnostics.phi_c]
            xc[L.XC_THETA_F] = diag[diagnostics.theta_c]
    return code, axis, value


_TEMPLATES = ("controller_eval", "controller_constrain", "controller_start")


@dataclass(frozen=True)
class Kernels:
    """The compiled controller functions of one controller law.

    Attributes
    ----------
    eval, constrain, start
        ``controller_eval``, ``controller_constrain`` and ``controller_start``
        bound to the law.
    law, constraint
        The law and its state-constraint hook.
    tag : str
        Names the compiled copies of the simulator made for this law
        (:func:`quadblf._compile.specialize.law_tag`), and for the reference
        bound with it if that is one from outside the package.
    reference
        The compiled reference evaluation the copies call in place of
        :func:`~quadblf.references.reference_kernel`: that function itself for
        the built-in references (:func:`~quadblf.references.reference_sampler`).
    """

    eval: Any
    constrain: Any
    start: Any
    law: Any
    constraint: Any
    tag: str
    reference: Any = reference_kernel


def controller_kernels(
    name: str, law: Any, constraint: Any = None, reference: Any = None
) -> Kernels:
    """The controller functions of a law, compiled on first use and kept for the process.

    Parameters
    ----------
    name : str
        The controller's registry name (part of the copies' tag).
    law : numba dispatcher
        The controller's law, with the signature of ``controller_eval``.
    constraint : numba dispatcher or None
        Its state-constraint hook ``(C, xc) -> int``; None: none.
    reference : Reference class, optional
        The reference the copies evaluate (``controller_start`` evaluates it at
        the start): None or a built-in one for the copies every built-in
        reference shares; one from outside the package gets copies of its own,
        with its ``eval`` bound in (:func:`~quadblf.references.reference_sampler`),
        tagged with the law's and the reference's names.
    """
    ref_tag = "" if reference is None else reference_tag(reference)
    sampler = reference_kernel if not ref_tag else reference_sampler(reference)

    def make() -> Kernels:
        hook = no_constraint if constraint is None else constraint
        if ref_tag:
            assert reference is not None
            tag = law_tag(f"{name}__{reference.name}", (law, constraint, reference.eval))
        else:
            tag = law_tag(name, (law, constraint))
        overrides = {"controller_law": law, "controller_state_constraint": hook}
        if ref_tag:  # else the templates' own reference_kernel: the copies of today
            overrides["reference_kernel"] = sampler
        k = instantiate(globals(), _TEMPLATES, overrides, tag)
        return Kernels(
            k["controller_eval"],
            k["controller_constrain"],
            k["controller_start"],
            law,
            hook,
            tag,
            sampler,
        )

    # threads simulating at once make one set of copies, not one each
    return compiled((__name__, name, law, constraint, ref_tag), make)
