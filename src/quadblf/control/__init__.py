"""Controllers: classical backstepping (section 4), adaptive (section 5), BLF (section 6).

All share :class:`~quadblf.control.base.Controller` and the outer loop of
:mod:`quadblf.control.outer` (eq. 45 and the command filter).
"""

from .adaptive import MAMBO_LIMITS_GAINS, Adaptive, AdaptiveGains
from .backstepping import Backstepping, BacksteppingGains
from .base import Controller, ControlOutput, Gains
from .blf import BLF, BLF_MAMBO_GAINS, BLFGains
from .outer import OuterLoopSettings

CONTROLLERS: dict[str, type[Controller]] = {
    Backstepping.name: Backstepping,
    Adaptive.name: Adaptive,
    BLF.name: BLF,
}
"""Controller classes by their CLI/config name."""

__all__ = [
    "Adaptive",
    "AdaptiveGains",
    "MAMBO_LIMITS_GAINS",
    "BLF",
    "BLFGains",
    "BLF_MAMBO_GAINS",
    "Backstepping",
    "BacksteppingGains",
    "CONTROLLERS",
    "Controller",
    "ControlOutput",
    "Gains",
    "OuterLoopSettings",
]
