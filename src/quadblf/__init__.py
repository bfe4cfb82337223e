"""quadblf: constrained nonlinear control of quadrotors.

Implements Khadhraoui, Zouaoui & Saad, *Barrier Lyapunov function and adaptive
backstepping-based control of a quadrotor UAV* (Robotica, 2023): the Parrot
Mambo model (eq. 2-4), classical backstepping (section 4), adaptive
backstepping (section 5) and BLF backstepping (section 6), with a fast
compiled simulator.

Quick start::

    from quadblf import Backstepping, simulate
    result = simulate(Backstepping())          # the paper scenario, 30 s
    print(result.status, result.metrics()["rmse"])

Many runs in parallel, with per-run metrics::

    from quadblf import MAMBO, Run, simulate_batch
    runs = [Run(Backstepping(nominal=MAMBO), vehicle=MAMBO.with_errors(m=e)) for e in (-0.2, 0.2)]
    out = simulate_batch(runs)
    print(out.to_dataframe()[["status", "rmse_x", "rmse_z"]])
"""

from .control import (
    BLF,
    LQR,
    PID,
    SE3,
    Adaptive,
    AdaptiveGains,
    Backstepping,
    BacksteppingGains,
    BLFGains,
    Controller,
    OuterLoopSettings,
)
from .errors import ConfigError
from .model.constraints import Constraints
from .model.dynamics import PlantSettings
from .model.parameters import MAMBO, VehicleParams
from .references import AttitudeTrajectory, Circle, Helix, Hover, Lemniscate, PaperTrajectory, Step
from .results.result import SimResult
from .results.status import Status
from .sim.batch import BatchResult, Run, simulate_batch
from .sim.settings import SimSettings
from .sim.single import simulate

__version__ = "0.1.0"

__all__ = [
    "MAMBO",
    "Adaptive",
    "AdaptiveGains",
    "AttitudeTrajectory",
    "BLF",
    "BLFGains",
    "Backstepping",
    "BatchResult",
    "BacksteppingGains",
    "Circle",
    "ConfigError",
    "Constraints",
    "Controller",
    "Helix",
    "Hover",
    "Lemniscate",
    "LQR",
    "PID",
    "SE3",
    "OuterLoopSettings",
    "PaperTrajectory",
    "PlantSettings",
    "Run",
    "SimResult",
    "SimSettings",
    "Status",
    "Step",
    "VehicleParams",
    "__version__",
    "simulate",
    "simulate_batch",
]
