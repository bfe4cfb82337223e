"""The interface every controller shares.

A controller is a frozen dataclass, declared in a module of its own, that
says everything about itself in class attributes (its ``name``, compiled
``law``, states, presets, ...: see :class:`Controller`) and knows how to pack
itself into the flat vector ``C`` that its law reads. The law is a pure numba
function with the signature of ``backstepping_eval``. The decorator
:func:`quadblf.control.register` makes the class known to the simulator, the
batch and sweep tables, the CLI and the configuration files;
``docs/controllers.md`` shows how to write one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, ClassVar, Self

import numpy as np

from .. import _layout as L
from .._compile.jit import kernel
from .._names import AXES, AXIS_UNITS
from ..errors import ConfigError, check_positive
from ..model.parameters import MAMBO, VehicleParams
from ..references import Reference, reference_sampler
from .checks import user_law_errors
from .dispatch import Kernels, controller_kernels
from .outer import OuterLoopSettings

__all__ = ["Controller", "ControlOutput", "Gains", "CascadeGains", "law"]


def law(fn: Any) -> Any:
    """Compile a controller's law (or its state-constraint hook) for quadblf's simulators.

    ``numba.njit`` with the options of quadblf's own kernels: machine code cached
    on disk (apart for each module the file is imported as), NumPy's error
    model, no reference counting. The law indexes its arrays with the names of
    :mod:`quadblf.layout` (``x[state.phi]``, ``r[reference.z_ddot]``,
    ``u_out[command.U1]``), which numba compiles as constants.

    Parameters
    ----------
    fn : callable
        ``fn(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag) -> (code,
        axis, value)`` (``docs/controllers.md``), or a hook ``fn(C, xc) -> int``.

    Returns
    -------
    numba dispatcher
        What ``Controller.law`` (or ``Controller.constrain``) takes.
    """
    return kernel(fn)


FILTER_STATE_NAMES = ("phi_f", "phi_f_dot", "theta_f", "theta_f_dot")


@dataclass(frozen=True)
class Gains:
    """Base of every gains type: a frozen dataclass of named float gains.

    Subclasses declare their gains as float fields with defaults. Each gain
    must be finite and positive, or non-negative for the names listed in
    :attr:`nonnegative`; :meth:`as_array` gives them in declaration order.
    """

    nonnegative: ClassVar[frozenset[str]] = frozenset()
    """Names of the gains that may be zero (integral gains, feed-forward weights)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(
                self,
                f.name,
                check_positive(
                    f"gains.{f.name}",
                    getattr(self, f.name),
                    allow_zero=f.name in self.nonnegative,
                ),
            )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The gains' names, in declaration order."""
        return tuple(f.name for f in fields(cls))

    def as_array(self) -> np.ndarray:
        """The gains in declaration order."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=float)

    def to_dict(self) -> dict[str, float]:
        """The gains by name."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], *, prefix: str = "gains", base: Gains | None = None
    ) -> Gains:
        """Build from a mapping, starting from ``base`` (default: the defaults); unknown
        keys raise :class:`~quadblf.errors.ConfigError`."""
        known = cls.names()
        for key in data:
            if key not in known:
                raise ConfigError(f"{prefix}.{key}", data[key], "one of " + ", ".join(known))
        start = {} if base is None else base.to_dict()
        return cls(**{**start, **data})


@dataclass(frozen=True)
class CascadeGains(Gains):
    """Twelve positive gains ``k1..k12`` of the paper's cascade (paper numbering: k1, k2
    roll; k3, k4 pitch; k5, k6 yaw; k7, k8 z; k9, k10 x; k11, k12 y). Subclasses set
    the defaults."""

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

    A controller class declares, as class attributes:

    ``name``
        Stable registry name (CLI ``--controller``, config ``[controller] type``,
        sweeps, result files): a lower-case identifier.
    ``kind``
        The integer ``C[C_KIND]`` of its packed vector: declared by the built-in
        controllers, given by the registry to the others.
    ``law``
        Its compiled law (``staticmethod`` of a :func:`quadblf._compile.jit.kernel`
        function with the signature of
        :func:`~quadblf.control.backstepping.backstepping_eval`).
    ``constrain``
        Optional compiled hook ``(C, xc) -> int`` applied to the controller
        states after every integration step (projection, integrator clamps);
        returns how many states it moved. ``None``: none.
    ``states_need_plant``
        True if the derivatives of its states between controller samples
        depend on the plant state (then its law is evaluated, with
        ``at_sample=False``, at every RK4 stage).
    ``uses_command_filter``
        True for the paper's cascade: the first four states are the command
        filter of :mod:`quadblf.control.outer`.
    ``extra_states``
        Names of its own states (after the filter's, if any).
    ``positive_slots``
        Optional slice of ``C`` whose entries must be positive (gains),
        checked by :func:`~quadblf.sim.batch.simulate_arrays`.
    ``presets``, ``default_preset``
        Named gain sets of its gains type, and the one a run uses when none is
        chosen (None: the gains type's defaults).
    ``label``, ``colour``
        How figures, tables and reports show it: its display name (empty: the
        registry name) and a Matplotlib colour (None: the next free one of
        :data:`quadblf.plots.PALETTE`). Read through
        :func:`quadblf.control.registry.label` and ``registry.colour``.
    ``paper_section``
        The section of Khadhraoui, Zouaoui & Saad (2023) that gives the law
        (4, 5, 6), None for a baseline: the paper study runs, in section order,
        the controllers that declare one (:func:`quadblf.control.registry.paper_controllers`).
    a ``gains`` field
        With a default; its type (a :class:`Gains` subclass) is the
        controller's gains type.

    and implements :meth:`_pack_extra` (gains and its own values into ``C``)
    and, if it writes other diagnostics than the outer loop's,
    :meth:`diagnostic_names`.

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
    law: ClassVar[Any] = None
    constrain: ClassVar[Any] = None
    states_need_plant: ClassVar[bool] = False
    uses_command_filter: ClassVar[bool] = True
    extra_states: ClassVar[tuple[str, ...]] = ()
    presets: ClassVar[dict[str, Gains]] = {}
    default_preset: ClassVar[str | None] = None
    reference: ClassVar[str] = ""
    """Where the law comes from (paper, section), for the docs' controller table."""
    label: ClassVar[str] = ""
    """Display name in figures and tables; empty: the registry ``name``."""
    colour: ClassVar[str | None] = None
    """Matplotlib colour of its series; None: the next free palette colour."""
    paper_section: ClassVar[int | None] = None
    runs_on: ClassVar[str] = "compiled"
    """Where its law runs: ``"compiled"`` (a numba law in the compiled loop: single runs,
    CPU and GPU batches, environments) or ``"host"`` (a Python policy called between
    compiled segments, :mod:`quadblf.control.host`: single runs and process batches)."""
    """Section of the paper that gives the law (4, 5, 6); None for a baseline."""
    positive_slots: ClassVar[slice | None] = None
    """Slots of ``C`` that must be positive (its gains), checked in stacked batch inputs."""

    outer: OuterLoopSettings = field(default_factory=OuterLoopSettings)
    nominal: VehicleParams | None = None

    def __post_init__(self) -> None:
        """Resolve ``gains`` given as a preset name (``BLF(gains="paper")``) and refuse
        gains of another type, a nominal model that is no vehicle, other outer-loop
        settings, naming the field."""
        gains = getattr(self, "gains", None)
        if isinstance(gains, str):
            if gains not in self.presets:
                names = ", ".join(self.presets) or "none (this controller has no presets)"
                raise ConfigError("gains", gains, f"a {self.name} preset: {names}")
            object.__setattr__(self, "gains", self.presets[gains])
        elif (gains is not None or any(f.name == "gains" for f in fields(self))) and (
            not isinstance(gains, self.gains_class())
        ):  # None too, where the class has gains: it would fail later, in pack()
            names = ", ".join(self.presets) or "none"
            raise ConfigError(
                "gains",
                gains,
                f"a {self.gains_class().__name__} or one of this controller's presets: {names}",
            )
        if self.nominal is not None and not isinstance(self.nominal, VehicleParams):
            raise ConfigError("nominal", self.nominal, "a VehicleParams (e.g. MAMBO) or None")
        if not isinstance(self.outer, OuterLoopSettings):
            raise ConfigError("outer", self.outer, "an OuterLoopSettings")

    @classmethod
    def default_gains(cls) -> Any:
        """The gains of the ``default_preset`` (the recommended one): what a controller
        built without ``gains`` flies, when its field's default is
        ``field(default_factory=lambda: MyController.default_gains())``."""
        if cls.default_preset is None or cls.default_preset not in cls.presets:
            raise TypeError(f"{cls.__name__}.default_gains() needs a default_preset")
        return cls.presets[cls.default_preset]

    @classmethod
    def preset(cls, name: str, **settings: Any) -> Self:
        """The controller with the gains of preset ``name`` (``BLF.preset("paper")``:
        the paper's printed gains); ``settings``: its other keyword arguments."""
        return cls(gains=name, **settings)  # type: ignore[call-arg]

    # -- what subclasses provide ------------------------------------------------
    @abstractmethod
    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        """Write gains and controller-specific values into ``C``."""

    def extra_state_names(self) -> tuple[str, ...]:
        """Names of the controller states beyond the command-filter states."""
        return self.extra_states

    def extra_initial_state(self, vehicle: VehicleParams) -> np.ndarray:
        """Initial values of the extra states."""
        return np.zeros(len(self.extra_state_names()))

    def diagnostic_names(self) -> tuple[str, ...]:
        """Which of ``_layout.DIAG_NAMES`` this controller fills."""
        return L.DIAG_NAMES[: L.D_TILTLIM + 1]

    @classmethod
    def gains_class(cls) -> type[Gains]:
        """The gain class of this controller (type of its ``gains`` field)."""
        if cls.default_preset in cls.presets:  # the field's default may be this preset
            return type(cls.presets[cls.default_preset])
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

    @classmethod
    def saved_names(cls, saved: dict[str, Any]) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The diagnostics and controller states a saved run of this class records, from its
        saved settings (``to_dict()``): those of the class's defaults."""
        made = cls()
        return made.diagnostic_names(), made.state_names()

    @classmethod
    def state_names_of(cls) -> tuple[str, ...]:
        """Names of all controller states of the class (command filter first, if any)."""
        return (FILTER_STATE_NAMES if cls.uses_command_filter else ()) + tuple(cls.extra_states)

    @classmethod
    def kernels(cls, reference: type[Reference] | None = None) -> Kernels:
        """The compiled controller functions of this class (made on first use).

        ``reference``: the class of the reference they fly; None or a built-in
        one for the functions every built-in reference shares, one from outside
        the package for functions of its own, with its ``eval`` bound in
        (:func:`~quadblf.control.dispatch.controller_kernels`).
        """
        return controller_kernels(cls.name, cls.law, cls.constrain, reference)

    # -- shared ---------------------------------------------------------------
    def state_names(self) -> tuple[str, ...]:
        """Names of all controller states (command filter first, if any)."""
        return (FILTER_STATE_NAMES if self.uses_command_filter else ()) + self.extra_state_names()

    @property
    def n_states(self) -> int:
        """Number of controller states integrated with the plant."""
        return len(self.state_names())

    @property
    def n_filter_states(self) -> int:
        """Number of command-filter states at the start of the controller states."""
        return L.NXC_FILTER if self.uses_command_filter else 0

    def model(self, vehicle: VehicleParams = MAMBO) -> VehicleParams:
        """The vehicle model the controller uses (``nominal`` or the plant's)."""
        return self.nominal if self.nominal is not None else vehicle

    def pack(self, vehicle: VehicleParams = MAMBO) -> np.ndarray:
        """Flat controller vector for the kernels (layout in ``quadblf._layout``)."""
        C = np.zeros(L.NC)
        C[L.C_KIND] = self.kind
        C[L.C_NXC] = self.n_states
        C[L.C_NEEDS_PLANT] = float(self.states_need_plant)
        C[L.C_FILTER] = float(self.uses_command_filter)
        C[L.C_V2] = float("V2" in self.diagnostic_names())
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

        Raises
        ------
        ConfigError
            If the initial tracking error of an axis lies on or beyond a barrier.
        """
        xc = np.concatenate([np.zeros(self.n_filter_states), self.extra_initial_state(vehicle)])
        n = max(xc.size, 1)
        with user_law_errors(type(self)):  # the law compiles here first: say where it fails
            code, axis, value = self.kernels(type(reference)).start(
                self.pack(vehicle),
                reference.pack(),
                np.ascontiguousarray(x0, dtype=float),
                float(t0),
                xc if xc.size else np.zeros(1),
                np.empty(L.NREF),
                np.empty(4),
                np.empty(n),
                np.empty(L.ND),
            )
        if code == L.CODE_BARRIER:
            raise self.barrier_start_error(int(axis), float(value), "x0")
        return xc

    def barrier_start_error(self, axis: int, value: float, prefix: str) -> ConfigError:
        """The error for a start whose ``axis`` tracking error ``value`` is outside a barrier."""
        name = AXES[axis]
        bounds = getattr(self, "constraints", None)
        where = ""
        if bounds is not None:
            lo, hi = bounds.bounds()[axis]
            where = f" ({lo:.4g}, {hi:.4g}) {AXIS_UNITS[name]}"
        return ConfigError(
            f"{prefix}.{name} (initial {name} error, actual - desired)",
            float(value),
            f"an error inside the {self.name} controller's barrier{where}: start on the "
            'reference (--start reference, or [initial_state] start = "reference"), widen '
            f"the barrier ([constraints] {name} = ...), or choose another controller",
        )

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
        C = self.pack(vehicle)
        if xc is None:
            xc = np.concatenate([np.zeros(self.n_filter_states), self.extra_initial_state(vehicle)])
        xc = np.ascontiguousarray(xc, dtype=float)
        if xc.shape != (self.n_states,):
            raise ConfigError("xc", xc.shape, f"shape ({self.n_states},)")
        r = np.empty(L.NREF)
        reference_sampler(reference)(reference.pack(), float(t), r)
        u = np.zeros(4)
        xcdot = np.zeros(max(self.n_states, 1))
        diag = np.zeros(L.ND)
        with user_law_errors(type(self)):
            code, axis, _value = self.kernels().eval(
                C,
                float(t),
                np.ascontiguousarray(x, dtype=float),
                xc if xc.size else np.zeros(1),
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
