"""The registered controllers that keep inside the bounds by other means than a BLF.

``mpc``
    Nonlinear model predictive control (:mod:`quadblf.control.mpc`): the model of
    eq. (2) over a horizon, the error bounds as state constraints with an exact
    L1 slack, the rotor-speed limits as input bounds, solved by IPOPT (CasADi).
``cbf``
    A control-barrier-function safety filter (:mod:`quadblf.control.cbf`) over any
    compiled controller (its ``inner``, backstepping by default): a small QP per
    control step keeps each error's high-order CBF condition and the rotor limits.

Both run on the host (:mod:`quadblf.control.host`) at their own rate, with the
plant compiled between calls; ``docs/constraints.md`` gives their formulations,
what they guarantee and what was measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, check_positive
from ..model.constraints import PAPER_CONSTRAINTS, Constraints
from ..model.parameters import MAMBO, VehicleParams
from . import registry
from .backstepping import Backstepping
from .base import Controller
from .cbf import CBF_PRESETS, CBFFilter, CBFGains, CBFSettings
from .host import HostController
from .mpc import MPC_PRESETS, MPCPolicy, MPCSettings, MPCWeights, flat_attitude

__all__ = ["MPC", "CBF"]


def _renamed(exc: ConfigError, prefix: str, own: str) -> ConfigError:
    """The error of a settings object, naming the key as the user wrote it."""
    name = exc.field
    if name.startswith(own + "."):
        name = prefix + name[len(own) :]
    return ConfigError(name, exc.value, exc.allowed)


def _settings(
    cls: type, table: dict[str, Any], prefix: str, own: str, extra: tuple[str, ...]
) -> tuple[Any, dict[str, Any]]:
    """A settings dataclass ``cls`` from the keys of ``table`` it knows, and the ``extra``
    keys apart; any other key raises :class:`ConfigError` naming it and the known ones."""
    known = tuple(f.name for f in fields(cls))
    rest: dict[str, Any] = {}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key in extra:
            rest[key] = value
        elif key in known:
            kwargs[key] = tuple(value) if isinstance(value, list) else value
        else:
            raise ConfigError(
                f"{prefix}.{key}", value, f"a {own} setting: {', '.join(extra + known)}"
            )
    try:
        settings = cls(**kwargs)
    except ConfigError as exc:
        raise _renamed(exc, prefix, own) from None
    return settings, rest


@registry.register
@dataclass(frozen=True, kw_only=True)
class MPC(HostController):
    """Nonlinear MPC (CasADi + IPOPT) of the quadrotor, at its own control rate.

    Parameters
    ----------
    gains : MPCWeights or str
        The cost's weights, or a preset name (``default``, ``smooth``, ``aggressive``).
    settings : MPCSettings
        Horizon, prediction model, solver settings (:class:`~quadblf.control.mpc.MPCSettings`).
    constraints : Constraints
        The error bounds it keeps (default: the paper's), the same object the BLF's
        barriers and the evaluator read. Its attitude errors are those against the
        reference's flat attitude, which it reports as ``phi_d``, ``theta_d``.
    rate : float
        Control rate (Hz); default 50.
    nominal : VehicleParams, optional
        The prediction model's parameters; None: the simulated vehicle.
    """

    name: ClassVar[str] = "mpc"
    kind: ClassVar[int] = 6
    label: ClassVar[str] = "MPC"
    colour: ClassVar[str | None] = "tab:pink"
    reference: ClassVar[str] = "nonlinear MPC (CasADi + IPOPT), docs/constraints.md"
    presets: ClassVar[dict[str, Any]] = MPC_PRESETS
    default_preset: ClassVar[str | None] = "default"

    gains: MPCWeights = field(default_factory=lambda: MPC_PRESETS["default"])
    settings: MPCSettings = field(default_factory=MPCSettings)
    constraints: Constraints = PAPER_CONSTRAINTS
    rate: float = 50.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.settings, MPCSettings):
            raise ConfigError("settings", self.settings, "an MPCSettings")
        if not isinstance(self.constraints, Constraints):
            raise ConfigError("constraints", self.constraints, "a Constraints")
        if self.inner is not None:
            raise ConfigError("inner", self.inner, "None (the MPC gives the whole command)")

    def start_attitude(
        self, reference: Any, vehicle: VehicleParams = MAMBO, t0: float = 0.0
    ) -> tuple[float, float]:
        """The reference's flat attitude at ``t0`` (what the MPC reports as ``phi_d``,
        ``theta_d``), for the prediction model's gravity."""
        ref = reference.evaluate(np.array([float(t0)]))
        g = (self.nominal or vehicle).g
        phi, theta = flat_attitude(ref.acceleration[0], float(ref.yaw[0]), g)
        return float(phi), float(theta)

    def policy_for_run(self) -> MPCPolicy:
        """A fresh MPC for one run (its program is built by ``reset``)."""
        return MPCPolicy(self.gains, self.settings)

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        """``rate`` and the :class:`~quadblf.control.mpc.MPCSettings` keys of a config's
        ``[controller]`` table; any other key raises :class:`ConfigError`."""
        settings, rest = _settings(MPCSettings, table, prefix, "mpc", ("rate",))
        out: dict[str, Any] = {"settings": settings}
        if "rate" in rest:
            out["rate"] = check_positive(f"{prefix}.rate", rest["rate"], "Hz")
        return out


@registry.register
@dataclass(frozen=True, kw_only=True)
class CBF(HostController):
    """A CBF safety filter over a compiled controller, at its own control rate.

    Parameters
    ----------
    gains : CBFGains or str
        The class-K rates and command weights, or a preset name (``default``,
        ``conservative``).
    settings : CBFSettings
        Which axes, slack, tolerances, solver (:class:`~quadblf.control.cbf.CBFSettings`).
    inner : Controller
        The compiled controller it filters (default :class:`Backstepping`), called at
        this controller's rate.
    constraints : Constraints
        The error bounds it keeps (default: the paper's).
    rate : float
        Control rate (Hz); default 200 (the Mambo's flight controller's).
    """

    name: ClassVar[str] = "cbf"
    kind: ClassVar[int] = 7
    label: ClassVar[str] = "CBF filter"
    colour: ClassVar[str | None] = "tab:olive"
    reference: ClassVar[str] = (
        "HOCBF safety filter (OSQP) over a compiled controller, docs/constraints.md"
    )
    presets: ClassVar[dict[str, Any]] = CBF_PRESETS
    default_preset: ClassVar[str | None] = "default"

    gains: CBFGains = field(default_factory=lambda: CBF_PRESETS["default"])
    settings: CBFSettings = field(default_factory=CBFSettings)
    constraints: Constraints = PAPER_CONSTRAINTS
    inner: Controller | None = field(default_factory=Backstepping)
    rate: float = 200.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.settings, CBFSettings):
            raise ConfigError("settings", self.settings, "a CBFSettings")
        if not isinstance(self.constraints, Constraints):
            raise ConfigError("constraints", self.constraints, "a Constraints")
        if self.inner is None:
            raise ConfigError(
                "inner", None, "a compiled controller to filter (e.g. Backstepping())"
            )

    def policy_for_run(self) -> CBFFilter:
        """A fresh filter for one run (its QP is set up by ``reset``)."""
        return CBFFilter(self.gains, self.settings)

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        """``rate``, ``inner`` (a compiled controller's name), ``inner_preset`` (one of its
        presets) and the :class:`~quadblf.control.cbf.CBFSettings` keys of a config's
        ``[controller]`` table; any other key raises :class:`ConfigError`."""
        settings, rest = _settings(
            CBFSettings, table, prefix, "cbf", ("rate", "inner", "inner_preset")
        )
        out: dict[str, Any] = {"settings": settings}
        if "rate" in rest:
            out["rate"] = check_positive(f"{prefix}.rate", rest["rate"], "Hz")
        name = rest.get("inner", "backstepping")
        compiled = registry.names("compiled")
        if name not in compiled:
            raise ConfigError(
                f"{prefix}.inner", name, "a compiled controller: " + ", ".join(compiled)
            )
        inner_cls = registry.get(name)
        gains = registry.preset_gains(
            inner_cls, rest.get("inner_preset"), preset_field=f"{prefix}.inner_preset"
        )
        out["inner"] = inner_cls(gains=gains)  # type: ignore[call-arg]
        return out
