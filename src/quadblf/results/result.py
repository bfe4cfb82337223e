"""The result of one run, as plain data: :class:`SimResult` and :func:`load_result`.

Its arrays are what the time loop recorded (:func:`from_record` wraps the
record without copying); its metrics are :mod:`quadblf.results.metrics`', its
files :mod:`quadblf.results.io`'s.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _layout as L
from .._names import REF_NAMES, STATE_NAMES
from .io import read_result_fields, save_result
from .metrics import summary
from .status import STATUS_OF_CODE, Status, event_quantity, status_message

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from ..control.base import Controller
    from ..model.dynamics import PlantSettings
    from ..model.parameters import VehicleParams
    from ..references import Reference
    from ..sim.settings import SimSettings


__all__ = ["SimResult", "load_result", "from_record"]


@dataclass
class SimResult:
    """Everything one closed-loop run produced.

    Attributes
    ----------
    t : (n,) s
        Sample times.
    x : (n, 12)
        Paper-form state (:data:`STATE_NAMES`; Euler-angle rates also for the
        rigid-body plant).
    reference : (n, 24)
        Reference sample (:data:`REF_NAMES`).
    u : (n, 4)
        ``[U1..U4]`` commanded by the controller, held from each sample time.
    u_applied : (n, 4)
        Inputs the plant received (after rotor saturation / motor lag).
    rotor_speeds : (n, 4)
        Signed rotor speeds (rad/s).
    rotor_out_of_range : (n, 4) bool
        Rotors whose *commanded* speed lies outside ``[omega_min, omega_max]``.
    diagnostics : dict of (n,) arrays
        Controller internals: desired angles (``phi_d`` ...), raw commands
        (``phi_c``, ``theta_c``), Lyapunov values, guards.
    controller_states : (n, n_states)
        With names in ``controller_state_names``.
    status : Status
    message : str
    t_end : float
        Time at which the run ended (s).
    event : dict
        ``{"time", "quantity", "value"}`` for an early end, else empty.
    settings : dict
        Every setting of the run (controller, vehicle, plant, reference,
        simulation), as plain data.
    wall_time : float
        Seconds spent in the kernel.
    projection_clips : int
        How many times an integration step carried a projected controller
        state (adaptive estimate) outside its interval and it was put back on
        the bound; 0 when the smooth projection sufficed.
    host : dict
        For a controller that runs on the host (:mod:`quadblf.control.host`): ``call_s``,
        the time each call of its policy took (s, an array), ``period_s``, the control
        period it had, and ``stats``, the policy's counters (solver fallbacks, filter
        interventions). Empty for a compiled controller.
    compact_every : int or None
        None for every sample of the run; k for a run read back from a
        ``compact`` save (:data:`quadblf.results.io.TIMESERIES_FORMATS`), which keeps
        every k-th sample and the last, in float32, for plotting. The metrics
        of such a run are those of its ``metrics.json`` (computed from every
        sample before saving), not those of these samples.
    """

    t: np.ndarray
    x: np.ndarray
    reference: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    rotor_speeds: np.ndarray
    rotor_out_of_range: np.ndarray
    diagnostics: dict[str, np.ndarray]
    controller_states: np.ndarray
    controller_state_names: tuple[str, ...]
    status: Status
    message: str
    t_end: float
    event: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0
    projection_clips: int = 0
    compact_every: int | None = None
    host: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        ctrl = self.settings.get("controller", {}).get("controller", "?")
        ref = self.settings.get("reference", {}).get("type", "?")
        return (
            f"SimResult(controller={ctrl!r}, reference={ref!r}, status={self.status.value!r}, "
            f"t_end={self.t_end:.6g}, samples={self.t.size}, message={self.message!r})"
        )

    @property
    def success(self) -> bool:
        """True if the run reached its final time."""
        return self.status is Status.COMPLETED

    def state(self, name: str) -> np.ndarray:
        """One state by name (e.g. ``"phi"``, ``"z_dot"``), shape (n,)."""
        return self.x[:, STATE_NAMES.index(name)]

    def ref(self, name: str) -> np.ndarray:
        """One reference signal by name (e.g. ``"x_d"``, ``"psi_d_dot"``)."""
        return self.reference[:, REF_NAMES.index(name)]

    @property
    def altitude(self) -> np.ndarray:
        """Height ``-z`` (m): the paper's z points down."""
        return -self.state("z")

    def desired(self, axis: str) -> np.ndarray:
        """Desired value of an axis as the controller tracks it.

        For ``phi`` and ``theta`` this is the controller's ``phi_d``/``theta_d``
        (command-filter output); zero for a controller that declares no such
        diagnostic (as the batch metrics measure it); for the others the
        reference.
        """
        if axis in ("phi", "theta"):
            d = self.diagnostics.get(f"{axis}_d")
            return d if d is not None else np.zeros_like(self.t)
        return self.ref(f"{axis}_d")

    def tracking_error(self, axis: str) -> np.ndarray:
        """``desired - actual`` for one of ``x, y, z, phi, theta, psi`` (m or rad)."""
        return self.desired(axis) - self.state(axis)

    def columns(self, *, full: bool = False) -> dict[str, np.ndarray]:
        """Recorded signals as named columns (the order of ``timeseries.csv``).

        ``full=True`` adds the reference's jerk and snap.
        """
        cols: dict[str, np.ndarray] = {"t": self.t}
        for n in ("x", "y", "z", "phi", "theta", "psi"):
            cols[n] = self.state(n)
        for n in ("x", "y", "z", "phi", "theta", "psi"):
            cols[f"{n}_d"] = self.desired(n)
        for i in range(4):
            cols[f"U{i + 1}"] = self.u[:, i]
        for n in ("x_dot", "y_dot", "z_dot", "phi_dot", "theta_dot", "psi_dot"):
            cols[n] = self.state(n)
        cols["altitude"] = 0.0 - self.state("z")
        for n in REF_NAMES:
            if n in cols:
                continue
            v = self.ref(n)
            attitude_ref = n.startswith(("phi_r", "theta_r"))
            if full or (attitude_ref and np.any(v != 0.0)) or not (attitude_ref or "ddd" in n):
                cols[n] = v
        for i in range(4):
            cols[f"U{i + 1}_applied"] = self.u_applied[:, i]
        for i in range(4):
            cols[f"w{i + 1}"] = self.rotor_speeds[:, i]
        cols["rotor_out_of_range"] = self.rotor_out_of_range.any(axis=1).astype(int)
        for n, v in self.diagnostics.items():
            if n not in cols:
                cols[n] = v
        for j, n in enumerate(self.controller_state_names):
            cols[n] = self.controller_states[:, j]
        return cols

    def to_dataframe(self, *, full: bool = False) -> pd.DataFrame:
        """Signals as a :class:`pandas.DataFrame` (see :meth:`columns`), SI units, angles in rad."""
        import pandas as pd

        return pd.DataFrame(self.columns(full=full))

    def metrics(self, **kwargs: Any) -> dict[str, Any]:
        """Summary metrics (see :func:`quadblf.results.metrics.summary`)."""
        return summary(self, **kwargs)

    def save(
        self,
        directory: str | Path,
        *,
        metrics: dict[str, Any] | None = None,
        timeseries: str = "csv",
    ) -> Path:
        """Write the time series (``timeseries`` = ``csv``, ``parquet`` or ``none``) and
        ``metrics.json`` into ``directory``.

        Files are written under temporary names and renamed, so a directory
        never holds a partial file.
        """

        return save_result(self, Path(directory), metrics=metrics, timeseries=timeseries)

    @classmethod
    def load(cls, directory: str | Path) -> SimResult:
        """Read a run folder written by :meth:`save` (see :func:`load_result`)."""
        return cls(**read_result_fields(Path(directory)))


def load_result(directory: str | Path) -> SimResult:
    """Rebuild a :class:`SimResult` from a folder written by :meth:`SimResult.save`.

    Reads ``timeseries.parquet`` or ``timeseries.csv``, and ``metrics.json``
    (:func:`quadblf.results.io.read_result_fields`).

    What the files do not hold comes back as zeros: the reference's jerk and
    snap, and which rotor (not whether any rotor) was out of range (all four
    columns carry the "any rotor" flag). Values carry the CSV's 9 significant
    digits, or the Parquet file's full float64; a ``compact`` series comes
    back with its float32 samples and ``compact_every`` set (see
    :class:`SimResult`).

    Raises
    ------
    ConfigError
        If a file is missing or lacks a required column, or the two files were
        not written together (:func:`quadblf.results.io.save_result` records the time
        series' digest in ``metrics.json``).
    """
    return SimResult.load(directory)


def from_record(
    rec: np.ndarray,
    code: int,
    t_event: float,
    axis: int,
    value: float,
    clips: int,
    wall: float,
    controller: Controller,
    vehicle: VehicleParams,
    plant: PlantSettings,
    reference: Reference,
    settings: SimSettings,
) -> SimResult:
    """A :class:`SimResult` whose arrays are views of the signal-major record ``rec``."""
    nxc = rec.shape[0] - L.REC_XC
    status = STATUS_OF_CODE[int(code)]
    event: dict[str, Any] = {}
    quantity = event_quantity(status, int(axis), controller.state_names())
    message = status_message(status, float(t_event), quantity, float(value), settings.tilt_limit)
    if status is not Status.COMPLETED:
        event = {"time": float(t_event), "quantity": quantity, "value": float(value)}
    names = controller.diagnostic_names()
    diagnostics = {n: rec[L.REC_DIAG + L.DIAG_NAMES.index(n)] for n in names}
    sat = rec[L.REC_SAT].astype(np.int64)
    out_of_range = ((sat[:, None] >> np.arange(4)) & 1).astype(bool)
    return SimResult(
        t=rec[L.REC_T],
        x=rec[L.REC_X : L.REC_X + L.NX].T,
        reference=rec[L.REC_REF : L.REC_REF + L.NREF].T,
        u=rec[L.REC_UCMD : L.REC_UCMD + 4].T,
        u_applied=rec[L.REC_UAPP : L.REC_UAPP + 4].T,
        rotor_speeds=rec[L.REC_W : L.REC_W + 4].T,
        rotor_out_of_range=out_of_range,
        diagnostics=diagnostics,
        controller_states=rec[L.REC_XC : L.REC_XC + nxc].T,
        controller_state_names=controller.state_names(),
        status=status,
        message=message,
        t_end=float(t_event) if status is not Status.COMPLETED else float(rec[L.REC_T, -1]),
        event=event,
        settings={
            "controller": controller.to_dict(),
            "vehicle": vehicle.to_dict(),
            "plant": asdict(plant),
            "reference": reference.to_dict(),
            "simulation": asdict(settings),
        },
        wall_time=wall,
        projection_clips=int(clips),
    )
