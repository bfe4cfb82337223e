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

from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from .. import _layout as L
from ..errors import ConfigError, check_positive
from ..model.parameters import MAMBO, VehicleParams
from .base import Controller, law
from .dispatch import Kernels, controller_kernels

if TYPE_CHECKING:  # pragma: no cover
    from ..model.constraints import Constraints
    from ..model.dynamics import PlantSettings
    from ..references import Reference

__all__ = [
    "HostContext",
    "HostInput",
    "HostPolicy",
    "HostController",
    "host_null_law",
    "passthrough",
]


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


@law
def host_null_law(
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
    """The compiled law of a host controller without an inner one: it commands nothing
    (its policy gives the whole command) and leaves the diagnostics as they are."""
    for i in range(4):
        u_out[i] = 0.0
    return L.CODE_OK, -1, 0.0


def passthrough(inp: HostInput) -> np.ndarray:
    """The policy that applies the inner controller's command unchanged (a compiled law
    run through the host path; picklable, so batches may run it in worker processes)."""
    return inp.u_nominal


def _policy_name(policy: Any) -> str:
    cls = type(policy)
    name = getattr(policy, "__qualname__", None) or cls.__qualname__
    module = getattr(policy, "__module__", None) or cls.__module__
    return f"{module}.{name}"


@dataclass(frozen=True, kw_only=True)
class HostController(Controller):
    """A controller whose law is a Python callable, called at its own control rate.

    Parameters
    ----------
    policy : HostPolicy or callable
        The law: an object with ``reset``, ``__call__`` and ``stats``
        (:class:`HostPolicy`), or a plain function ``f(inp: HostInput) -> u``.
        Subclasses (``mpc``, ``cbf``) build theirs from their settings instead.
    inner : Controller, optional
        A compiled controller the policy wraps: its law runs in the compiled
        loop, its states integrated with the plant, and its command reaches the
        policy as ``inp.u_nominal``. None: the policy gives the whole command.
    rate : float
        The control rate (Hz): the policy is called every ``1/rate`` s, which
        must be a whole number of integration steps; the command is held in
        between. It is this controller's, whatever ``simulation.controller_rate``.
    nominal : VehicleParams, optional
        The model the policy is told it flies (``HostContext.vehicle``); None: the
        simulated vehicle. An inner controller keeps its own ``nominal``.
    """

    name: ClassVar[str] = "host"
    kind: ClassVar[int] = 90
    law: ClassVar[Any] = staticmethod(host_null_law)
    uses_command_filter: ClassVar[bool] = False
    runs_on: ClassVar[str] = "host"
    reference: ClassVar[str] = "any Python callable (quadblf.control.host)"

    policy: Any = None
    inner: Controller | None = None
    rate: float = 100.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "rate", check_positive("rate", self.rate, "Hz"))
        if self.inner is not None:
            if not isinstance(self.inner, Controller) or isinstance(self.inner, HostController):
                raise ConfigError(
                    "inner", self.inner, "a compiled controller (e.g. Backstepping()) or None"
                )
        if type(self) is HostController and not callable(self.policy):
            raise ConfigError(
                "policy", self.policy, "a callable f(inp: HostInput) -> [U1, U2, U3, U4]"
            )

    # -- the policy -------------------------------------------------------------
    def policy_for_run(self) -> Any:
        """The policy one run calls: the one given (reset before each run), wrapped
        when it is a plain function. Subclasses build a fresh one per run."""
        p = self.policy
        if all(hasattr(p, m) for m in ("reset", "stats")):
            return p
        return _FunctionPolicy(p)

    def start_attitude(
        self, reference: Any, vehicle: VehicleParams = MAMBO, t0: float = 0.0
    ) -> tuple[float, float]:
        """The desired roll and pitch (rad) at the start of a run without an inner
        controller, which the attitude errors are measured against: level, as the
        diagnostics stand until a policy writes ``phi_d``, ``theta_d``. A controller
        whose policy reports its own desired attitude overrides this
        (:class:`~quadblf.control.MPC`); with an inner controller, ``quadblf.certify``
        solves the inner one's instead."""
        return 0.0, 0.0

    def period(self, dt: float) -> tuple[float, int]:
        """The control period (s) and its number of integration steps ``dt``.

        Raises
        ------
        ConfigError
            If ``1/rate`` is not a whole number (>= 1) of steps.
        """
        n = round(1.0 / (self.rate * dt))
        if n < 1 or abs(n * dt * self.rate - 1.0) > 1e-9:
            raise ConfigError(
                "rate",
                self.rate,
                f"a rate whose period 1/rate is a whole number of steps of {dt:g} s "
                f"(at most {1.0 / dt:g} Hz)",
            )
        return n * dt, n

    # -- the compiled part: the inner controller's, or the null law ---------------
    def run_kernels(self, reference: Any = None) -> Kernels:
        """The compiled functions the host run's loop calls (the inner controller's)."""
        if self.inner is not None:
            return self.inner.kernels(reference)
        return controller_kernels(type(self).name, host_null_law, None, reference)

    def pack(self, vehicle: VehicleParams = MAMBO) -> np.ndarray:
        """The inner controller's vector, or one with no states and no filter."""
        if self.inner is not None:
            return self.inner.pack(vehicle)
        return super().pack(vehicle)

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        return None

    def state_names(self) -> tuple[str, ...]:
        """The inner controller's states (a policy keeps its own in Python)."""
        return () if self.inner is None else self.inner.state_names()

    def diagnostic_names(self) -> tuple[str, ...]:
        """The inner controller's diagnostics; the desired attitude without one."""
        if self.inner is not None:
            return self.inner.diagnostic_names()
        return ("phi_d", "theta_d")

    @classmethod
    def saved_names(cls, saved: dict[str, Any]) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Those of the inner controller the saved run wrapped; the desired attitude and no
        states without one."""
        from . import registry

        inner = saved.get("inner")
        if isinstance(inner, dict) and inner.get("controller") in registry.names("compiled"):
            return registry.get(inner["controller"]).saved_names(inner)
        return ("phi_d", "theta_d"), ()

    def initial_state(
        self, x0: np.ndarray, reference: Any, vehicle: VehicleParams = MAMBO, t0: float = 0.0
    ) -> np.ndarray:
        """The inner controller's initial states (none without one)."""
        if self.inner is not None:
            return self.inner.initial_state(x0, reference, vehicle, t0)
        return np.zeros(0)

    def to_dict(self) -> dict[str, Any]:
        """Settings as plain data: the policy by its qualified name."""
        d: dict[str, Any] = {"controller": self.name, "rate": self.rate}
        if type(self) is HostController:
            d["policy"] = _policy_name(self.policy)
        d["inner"] = None if self.inner is None else self.inner.to_dict()
        d["nominal"] = None if self.nominal is None else self.nominal.to_dict()
        for f in fields(self):
            if f.name in ("policy", "inner", "nominal", "rate", "outer"):
                continue
            v = getattr(self, f.name)
            if hasattr(v, "to_dict"):
                v = v.to_dict()
            elif is_dataclass(v) and not isinstance(v, type):
                v = asdict(v)
            d[f.name] = v
        return d


@dataclass
class _FunctionPolicy:
    """A plain function as a :class:`HostPolicy` (nothing to reset, nothing counted)."""

    fn: Any
    counters: dict[str, float] = field(default_factory=dict)

    def reset(self, context: HostContext) -> None:
        return None

    def __call__(self, inp: HostInput) -> Any:
        return self.fn(inp)

    def stats(self) -> dict[str, float]:
        return {}
