"""Integration settings of a run: duration, step, controller rate, record, tilt limit.

The one place where the time step's default (1 ms) and the other defaults of the
integrator are stated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ConfigError, check_int, check_positive, check_range

__all__ = ["SimSettings"]


@dataclass(frozen=True)
class SimSettings:
    """Integration settings.

    Parameters
    ----------
    duration : float
        Final time (s). Default 30 (paper section 7).
    dt : float
        RK4 step (s). Default 1e-3.
    controller_rate : float or None
        Controller sample rate (Hz). ``None`` (default): every step. The
        Mambo's flight controller runs at 200 Hz; ``1/controller_rate`` must be
        a whole multiple of ``dt``.
    record_every : int
        Keep every n-th step in the result. Default 1.
    tilt_limit : float
        |phi| or |theta| (rad) at which the run stops with
        ``Status.TILT_LIMIT``. Default 85 deg; in (0, pi/2).
    max_steps : int
        Largest number of RK4 steps (``duration / dt``) a run may take: a bound
        on the work asked for, checked here, before anything is allocated.
        Default 10^8 (about a minute of computing); raise it for longer runs.
    """

    duration: float = 30.0
    dt: float = 1e-3
    controller_rate: float | None = None
    record_every: int = 1
    tilt_limit: float = math.radians(85.0)
    max_steps: int = 100_000_000

    def __post_init__(self) -> None:
        duration = check_positive("simulation.duration", self.duration, "s")
        dt = check_range("simulation.dt", self.dt, 0.0, 0.1, "s", low_open=True)
        if dt > duration:
            raise ConfigError("simulation.dt", self.dt, f"<= simulation.duration = {self.duration}")
        max_steps = check_int("simulation.max_steps", self.max_steps, 1)
        steps = duration / dt
        if steps > max_steps:
            raise ConfigError(
                "simulation.duration",
                self.duration,
                f"at most simulation.max_steps = {max_steps:.3g} RK4 steps, but duration / dt "
                f"= {steps:.3g}: shorten the run, lengthen dt, or raise simulation.max_steps",
            )
        if self.controller_rate is not None:
            rate = check_positive("simulation.controller_rate", self.controller_rate, "Hz")
            # the period 1/rate lies in [dt, duration]; the products cannot overflow
            if rate * dt > 1.0 + 1e-9 or rate * duration < 1.0:
                raise ConfigError(
                    "simulation.controller_rate",
                    self.controller_rate,
                    f"a rate in [1/duration, 1/dt] = [{1 / duration:.4g}, {1 / dt:.4g}] Hz",
                )
            ratio = 1.0 / (rate * dt)
            if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
                raise ConfigError(
                    "simulation.controller_rate",
                    self.controller_rate,
                    f"a rate whose period is a whole multiple of dt = {self.dt} s",
                )
        if (
            isinstance(self.record_every, bool)
            or not isinstance(self.record_every, int)
            or self.record_every < 1
        ):
            raise ConfigError("simulation.record_every", self.record_every, "an integer >= 1")
        check_range(
            "simulation.tilt_limit",
            self.tilt_limit,
            0.0,
            math.pi / 2,
            "rad",
            low_open=True,
            high_open=True,
        )

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps."""
        return int(round(self.duration / self.dt))

    @property
    def control_every(self) -> int:
        """Controller period in steps."""
        if self.controller_rate is None:
            return 1
        return int(round(1.0 / (self.controller_rate * self.dt)))
