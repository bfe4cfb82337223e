"""The interface every controller shares.

A controller is a frozen dataclass that knows how to pack itself into the flat
vector ``C`` read by the compiled dispatcher
(:func:`quadblf.control.dispatch.controller_eval`). The law itself is a pure
numba function in the controller's own module (``control/backstepping.py``,
``control/adaptive.py``, ``control/blf.py``). To add a controller: subclass
:class:`Controller`, write its kernel with the signature of
``backstepping_eval``, and add a branch to ``controller_eval``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from .. import _layout as L
from ..errors import ConfigError, check_positive
from ..parameters import MAMBO, VehicleParams
from ..references import Reference
from .outer import OuterLoopSettings

__all__ = ["Controller", "ControlOutput", "Gains"]

FILTER_STATE_NAMES = ("phi_f", "phi_f_dot", "theta_f", "theta_f_dot")


@dataclass(frozen=True)
class Gains:
    """Twelve positive gains ``k1..k12`` (paper numbering: k1, k2 roll; k3, k4 pitch;
    k5, k6 yaw; k7, k8 z; k9, k10 x; k11, k12 y). Subclasses set the defaults."""

    k1: float
    k2: float
    k3: float
    k4: float
    k5: float
    k6: float
    k7: float
    k8: float
    k9: float
    k10: float
    k11: float
    k12: float

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(
                self, f.name, check_positive(f"gains.{f.name}", getattr(self, f.name))
            )

    def as_array(self) -> np.ndarray:
        """``[k1, ..., k12]``."""
        return np.array([getattr(self, f"k{i}") for i in range(1, 13)], dtype=float)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, prefix: str = "gains") -> Gains:
        """Build from a mapping, starting from the defaults; unknown keys raise."""
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ConfigError(f"{prefix}.{key}", data[key], "one of k1 .. k12")
        return cls(**data)


@dataclass(frozen=True)
class ControlOutput:
    """One evaluation of a controller (see :meth:`Controller.evaluate`).

    Attributes
    ----------
    u : (4,)
        ``[U1 (N), U2, U3, U4 (N m)]``.
    state_derivative : (n_states,)
        Derivative of the controller's own states.
    diagnostics : dict
        Named internal signals (desired angles, Lyapunov values, ...).
    code : int
        0 if the law is defined here; 1 if an error reached its barrier.
    axis : int
        Axis index (phi, theta, psi, z, x, y) for code 1.
    """

    u: np.ndarray
    state_derivative: np.ndarray
    diagnostics: dict[str, float]
    code: int
    axis: int


@dataclass(frozen=True, kw_only=True)
class Controller(ABC):
    """Base class of controllers.

    Parameters
    ----------
    outer : OuterLoopSettings
        Attitude commands from the position loop and their derivatives.
    nominal : VehicleParams or None
        The model the controller is designed on. ``None`` (default): the
        simulated vehicle itself (perfect knowledge, as in the paper).
    """

    kind: ClassVar[int] = -1
    name: ClassVar[str] = ""
    outer: OuterLoopSettings = field(default_factory=OuterLoopSettings)
    nominal: VehicleParams | None = None

    # -- what subclasses provide ------------------------------------------------
    @abstractmethod
    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        """Write gains and controller-specific values into ``C``."""

    def extra_state_names(self) -> tuple[str, ...]:
        """Names of the controller states beyond the four command-filter states."""
        return ()

    def extra_initial_state(self, vehicle: VehicleParams) -> np.ndarray:
        """Initial values of the extra states."""
        return np.zeros(len(self.extra_state_names()))

    def diagnostic_names(self) -> tuple[str, ...]:
        """Which of ``_layout.DIAG_NAMES`` this controller fills."""
        return L.DIAG_NAMES[: L.D_TILTLIM + 1]

    @classmethod
    def gains_class(cls) -> type[Gains]:
        """The gain class of this controller (type of its ``gains`` field)."""
        for f in fields(cls):
            if f.name == "gains" and f.default_factory is not MISSING:
                return type(f.default_factory())
        raise TypeError(f"{cls.__name__} has no gains field")  # pragma: no cover

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        """Controller-specific keyword arguments from a config table.

        The base controller has none: any key raises :class:`ConfigError`.
        Subclasses with settings override this.
        """
        for key, value in table.items():
            raise ConfigError(
                f"{prefix}.{key}", value, f"no such setting for the {cls.name} controller"
            )
        return {}

    # -- shared ---------------------------------------------------------------
    def state_names(self) -> tuple[str, ...]:
        """Names of all controller states (command filter first)."""
        return FILTER_STATE_NAMES + self.extra_state_names()

    @property
    def n_states(self) -> int:
        """Number of controller states integrated with the plant."""
        return len(self.state_names())

    def model(self, vehicle: VehicleParams = MAMBO) -> VehicleParams:
        """The vehicle model the controller uses (``nominal`` or the plant's)."""
        return self.nominal if self.nominal is not None else vehicle

    def pack(self, vehicle: VehicleParams = MAMBO) -> np.ndarray:
        """Flat controller vector for the kernels (layout in ``quadblf._layout``)."""
        C = np.zeros(L.NC)
        C[L.C_KIND] = self.kind
        C[L.C_NXC] = self.n_states
        self.outer.pack_into(C)
        C[L.C_NOM : L.C_NOM + 7] = self.model(vehicle).nominal_vector()
        self._pack_extra(C, vehicle)
        return C

    def initial_state(
        self, x0: np.ndarray, reference: Reference, vehicle: VehicleParams = MAMBO, t0: float = 0.0
    ) -> np.ndarray:
        """Controller states at the start of a run.

        The command filter starts at the first commanded roll and pitch with
        zero rates (no start-up transient); extra states from
        :meth:`extra_initial_state`.
        """
        from .dispatch import controller_start

        xc = np.concatenate([np.zeros(L.NXC_FILTER), self.extra_initial_state(vehicle)])
        n = max(xc.size, 1)
        code, axis = controller_start(
            self.pack(vehicle),
            reference.pack(),
            np.ascontiguousarray(x0, dtype=float),
            float(t0),
            xc,
            np.empty(L.NREF),
            np.empty(4),
            np.empty(n),
            np.empty(L.ND),
        )
        if code == L.CODE_BARRIER:
            name = ("phi", "theta", "psi", "z", "x", "y")[axis]
            raise ConfigError(
                f"x0.{name}",
                list(map(float, x0)),
                f"an initial state whose {name} tracking error lies inside its barrier "
                "(the BLF guarantee needs lower < e(0) < upper)",
            )
        return xc

    def evaluate(
        self,
        t: float,
        x: np.ndarray,
        reference: Reference,
        *,
        xc: np.ndarray | None = None,
        omega_r: float = 0.0,
        vehicle: VehicleParams = MAMBO,
    ) -> ControlOutput:
        """Evaluate the control law once (not on the hot path; for tests and exploration).

        Parameters
        ----------
        t : float
            Time (s).
        x : (12,) array
            Paper-form state.
        reference : Reference
        xc : (n_states,) array, optional
            Controller states; default: filter at rest at zero, extra states at
            their initial values.
        omega_r : float
            Rotor-speed imbalance the law compensates (rad/s).
        vehicle : VehicleParams
            Used when ``nominal`` is None.
        """
        from .dispatch import controller_eval

        C = self.pack(vehicle)
        if xc is None:
            xc = np.concatenate([np.zeros(L.NXC_FILTER), self.extra_initial_state(vehicle)])
        xc = np.ascontiguousarray(xc, dtype=float)
        if xc.shape != (self.n_states,):
            raise ConfigError("xc", xc.shape, f"shape ({self.n_states},)")
        r = np.empty(L.NREF)
        from ..references import reference_kernel

        reference_kernel(reference.pack(), float(t), r)
        u = np.zeros(4)
        xcdot = np.zeros(max(self.n_states, 1))
        diag = np.zeros(L.ND)
        code, axis, _value = controller_eval(
            C,
            float(t),
            np.ascontiguousarray(x, dtype=float),
            xc,
            r,
            float(omega_r),
            u,
            True,
            u,
            xcdot,
            diag,
        )
        names = self.diagnostic_names()
        return ControlOutput(
            u=u.copy(),
            state_derivative=xcdot[: self.n_states].copy(),
            diagnostics={n: float(diag[L.DIAG_NAMES.index(n)]) for n in names},
            code=int(code),
            axis=int(axis),
        )

    def to_dict(self) -> dict[str, Any]:
        """All settings as a plain mapping (for manifests and metrics files)."""
        d = asdict(self)
        d["controller"] = self.name
        return d
