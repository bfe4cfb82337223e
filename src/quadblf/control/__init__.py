"""Controllers, one module each, and the registry that knows them.

The paper's three: classical backstepping (section 4), adaptive (section 5),
BLF (section 6), sharing the outer loop of :mod:`quadblf.control.outer`
(eq. 45 and the command filter). Importing this package registers every
built-in controller (:mod:`quadblf.control.registry`); a controller of your
own is one class decorated with :func:`register` (``docs/controllers.md``).

May import: the foundation (``quadblf.errors``, ``quadblf._layout``,
``quadblf._compile``'s ``jit`` and ``specialize``), the model and the references;
never the results or the simulators, which call the laws.
"""

from . import registry
from .adaptive import MAMBO_LIMITS_GAINS, Adaptive, AdaptiveGains
from .backstepping import Backstepping, BacksteppingGains
from .base import CascadeGains, Controller, ControlOutput, Gains, law
from .blf import BLF, BLF_MAMBO_GAINS, BLFGains
from .constrained import CBF, MPC
from .host import HostContext, HostController, HostInput, HostPolicy
from .lqr import LQR, LQRGains
from .outer import OuterLoopSettings
from .pid import PID, PIDGains
from .registry import register, unregister
from .se3 import SE3, SE3Gains

CONTROLLERS = registry.REGISTERED
"""Controller classes by registry name (a live, read-only view of the registry)."""

__all__ = [
    "Adaptive",
    "AdaptiveGains",
    "MAMBO_LIMITS_GAINS",
    "BLF",
    "BLFGains",
    "BLF_MAMBO_GAINS",
    "CBF",
    "HostContext",
    "HostController",
    "HostInput",
    "HostPolicy",
    "MPC",
    "Backstepping",
    "BacksteppingGains",
    "CONTROLLERS",
    "CascadeGains",
    "Controller",
    "ControlOutput",
    "Gains",
    "LQR",
    "LQRGains",
    "law",
    "OuterLoopSettings",
    "PID",
    "PIDGains",
    "register",
    "SE3",
    "SE3Gains",
    "registry",
    "unregister",
]
