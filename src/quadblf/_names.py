"""Names shared by the whole package, defined once: states, axes, reference signals.

Nothing here imports any other part of quadblf but the public slot names
(:mod:`quadblf.layout`), so every module may import it.
"""

from __future__ import annotations

from .layout import reference, state

__all__ = ["STATE_NAMES", "AXES", "TABLE_AXES", "ANGLE_AXES", "REF_NAMES", "AXIS_UNITS"]

STATE_NAMES = state.NAMES
"""Paper state order (eq. 4); angles rad, rates rad/s, positions m (z down)."""

AXES = ("phi", "theta", "psi", "z", "x", "y")
"""The six controlled axes in the order of the kernels: controller codes, constraint
bounds, per-axis metrics (``quadblf._layout.M_*``)."""

TABLE_AXES = ("x", "y", "z", "phi", "theta", "psi")
"""The same axes in the column order of the paper's Table II, used by every table
and report (a presentation order only: no kernel indexes by it)."""

ANGLE_AXES = ("phi", "theta", "psi")
"""The axes whose errors are angles (reported in degrees by the RMSE tables)."""

AXIS_UNITS = {"phi": "rad", "theta": "rad", "psi": "rad", "z": "m", "x": "m", "y": "m"}
"""SI unit of each axis' error."""

REF_NAMES = tuple(
    n if n.startswith(("phi_r", "theta_r")) else n.replace("_", "_d_", 1) if "_" in n else n + "_d"
    for n in reference.NAMES
)
"""Names of the reference sample's 24 entries (``quadblf._layout`` ``REF_*``)."""
