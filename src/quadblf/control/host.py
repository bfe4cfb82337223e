"""Controllers that run on the host: a Python callable at its own control rate.

A *host policy* is any Python object that maps the measured state and the
reference at a control sample to the command ``[U1 (N), U2, U3, U4 (N m)]``:
nonlinear MPC (:mod:`quadblf.control.mpc`), a CBF safety filter over a
compiled controller (:mod:`quadblf.control.cbf`), a trained policy, or any
user code. The compiled plant steps between its calls with the command held
(zero-order hold), with motor lag, rotor limits, wind and noise exactly as for
every other controller (:mod:`quadblf.sim.host`).

A policy may wrap a compiled controller (its *inner* controller, e.g.
backstepping under a CBF filter): the inner law runs in the compiled loop as
it always does, its own states integrated with the plant, and its command at
the sample reaches the policy as :attr:`HostInput.u_nominal`.

What a policy implements (:class:`HostPolicy`): ``reset(context)`` once before
each run, ``__call__(inp) -> u`` at each sample, and ``stats()`` after the run
(counters it wants reported, e.g. solver fallbacks or filter interventions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ..model.constraints import Constraints
    from ..model.dynamics import PlantSettings
    from ..model.parameters import VehicleParams
    from ..references import Reference

__all__ = ["HostContext", "HostInput", "HostPolicy"]


@dataclass(frozen=True)
class HostContext:
    """What a host policy may know of the run it is about to fly (given to ``reset``).

    Attributes
    ----------
    vehicle : VehicleParams
        The model the controller is designed on: its ``nominal`` model, or the
        simulated vehicle when it has none (perfect knowledge, as in the paper).
    plant : PlantSettings
        The simulated plant's settings: ``rotor_saturation`` says whether the
        rotor-speed limits ``vehicle.omega_min``/``omega_max`` act.
    reference : Reference
        The reference flown; ``reference.evaluate(t)`` samples it at any time
        (for a prediction horizon).
    constraints : Constraints
        The bounds on the tracking errors the run is measured against.
    period : float
        The control period (s): the time between two calls, and the budget of each.
    dt : float
        The plant's integration step (s).
    """

    vehicle: VehicleParams
    plant: PlantSettings
    reference: Reference
    constraints: Constraints
    period: float
    dt: float


@dataclass
class HostInput:
    """One control sample, as a host policy receives it.

    Attributes
    ----------
    t : float
        Time (s).
    x : (12,) array
        The measured paper-form state (with the measurement noise, if any):
        ``phi, phi', theta, theta', psi, psi', z, z', x, x', y, y'``
        (:mod:`quadblf.layout.state`; z points down). Read only.
    r : (24,) array
        The reference sample at ``t`` (:mod:`quadblf.layout.reference`:
        position with four derivatives per axis, yaw with two, attitude
        references). Read only.
    u_nominal : (4,) array
        The inner compiled controller's command at this sample; zeros when the
        policy wraps none. Read only.
    diag : (22,) array
        The diagnostics of the sample (:mod:`quadblf.layout.diagnostics`): the
        inner controller's, which the policy may overwrite (an MPC writes the
        desired attitude ``diag[diagnostics.phi_d]``, ``theta_d`` its attitude
        errors are measured against). Held until the next sample.
    budget : float
        The time this call may take (s): the control period.
    """

    t: float
    x: np.ndarray
    r: np.ndarray
    u_nominal: np.ndarray
    diag: np.ndarray
    budget: float


@runtime_checkable
class HostPolicy(Protocol):
    """A controller that runs on the host (see the module docstring)."""

    def reset(self, context: HostContext) -> None:
        """Prepare a run (called once before its first sample)."""

    def __call__(self, inp: HostInput) -> Any:
        """The command ``[U1, U2, U3, U4]`` (4 finite floats) at this sample."""

    def stats(self) -> dict[str, float]:
        """Counters of the run just flown (named, e.g. ``fallbacks``), for its metrics."""
