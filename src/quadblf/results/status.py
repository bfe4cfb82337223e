"""How a run ended: the status codes of the kernels, their names and messages.

Defined once for single runs (:func:`quadblf.simulate`) and batches
(:func:`quadblf.simulate_batch`, sweeps, certify), with the tracking verdict
of a run (:class:`Tracking`). Where a status is stored as text (``metrics.json``,
CSV, Parquet) it is the member's ``value``.
"""

from __future__ import annotations

from enum import Enum

from .. import _layout as L
from .._names import AXES, STATE_NAMES

__all__ = ["Status", "Tracking", "STATUS_OF_CODE", "event_quantity", "status_message"]


class Status(Enum):
    """How a run ended."""

    COMPLETED = "completed"
    """The run reached its final time."""
    NONFINITE = "non_finite"
    """A state or control value became NaN or infinite."""
    TILT_LIMIT = "tilt_limit"
    """|phi| or |theta| reached the tilt limit (eq. 45 and U1 singular near pi/2)."""
    BARRIER_LEFT = "barrier_left"
    """A barrier controller's tracking error reached its barrier."""
    REFUSED_START = "refused_start"
    """Never flown: a sweep's or certify's BLF start lay outside a barrier (no kernel
    code; a single run raises ``ConfigError`` for such a start instead)."""


class Tracking(Enum):
    """Whether a run tracked its reference (:func:`quadblf.results.metrics.tracking_verdict`)."""

    CONVERGED = "converged"
    """Completed, and the position error stayed within tolerance over the last fifth."""
    NOT_CONVERGED = "not_converged"
    """Anything else short of diverging (still off its reference, or left a barrier)."""
    DIVERGED = "diverged"
    """Ended non-finite or at the tilt limit, or a position error passed 2 m."""


STATUS_OF_CODE = {
    L.ST_COMPLETED: Status.COMPLETED,
    L.ST_NONFINITE: Status.NONFINITE,
    L.ST_TILT: Status.TILT_LIMIT,
    L.ST_BARRIER: Status.BARRIER_LEFT,
}
"""The :class:`Status` of each kernel status code ``ST_*``."""


def event_quantity(status: Status, axis: int, state_names: tuple[str, ...] = ()) -> str:
    """Name of the quantity that ended a run (the kernel's event index ``axis``).

    ``state_names``: the controller's state names, for a non-finite controller state.
    """
    if status is Status.NONFINITE:
        if axis >= L.EV_CONTROL:
            return f"U{axis - L.EV_CONTROL + 1}"
        if axis < L.NX:
            return STATE_NAMES[axis]
        if axis < L.NXP:
            return f"w{axis - L.NX + 1}"  # motor state (rotor speed), as in timeseries.csv
        i = axis - L.NXP
        return state_names[i] if i < len(state_names) else f"controller_state_{i}"
    if status is Status.TILT_LIMIT:
        return ("phi", "theta")[axis]
    if status is Status.BARRIER_LEFT:
        return AXES[axis]
    return ""


def status_message(
    status: Status, t_event: float, quantity: str, value: float, tilt_limit: float
) -> str:
    """The one-line message of a run's end (``SimResult.message``)."""
    if status is Status.COMPLETED:
        return f"completed at t = {t_event:.6g} s"
    if status is Status.NONFINITE:
        return f"{quantity} became non-finite at t = {t_event:.6g} s"
    if status is Status.TILT_LIMIT:
        return (
            f"|{quantity}| = {abs(value):.4g} rad reached the tilt limit "
            f"{tilt_limit:.4g} rad at t = {t_event:.6g} s"
        )
    return f"the {quantity} error {value:.6g} reached its barrier at t = {t_event:.6g} s"
