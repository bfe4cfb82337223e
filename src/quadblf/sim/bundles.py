"""The typed bundles the compiled kernels pass each other, instead of long argument lists.

The time loop, its RK4 step and stages, the batch and GPU kernels and the
Gymnasium environments' kernels (:mod:`quadblf.envs._kernel`) share these
named tuples. numba compiles a named tuple of arrays and scalars to a plain
struct of its fields: ``V.P`` costs what the argument ``P`` cost, and a
function that takes a bundle is compiled to the same machine code as one
that takes its fields (``docs/performance.md`` has the A/B measurement).

What travels together:

* :class:`Vectors`: what a run *is* -- plant, controller and reference vectors
  (layout :mod:`quadblf._layout`) and the wind samples;
* :class:`Steps`: the fixed time grid and the run's end conditions;
* :class:`Outputs`: what a run writes and measures against (record, metric
  vector, constraint bounds, convergence tolerance, steady window);
* :class:`Work`: the preallocated work arrays of one run
  (:func:`quadblf.sim.kernel.work_arrays`);
* :class:`Held`: the quantities held from one controller sample to the next
  (commanded and applied input, rotor speeds, the controller-state
  derivatives and diagnostics of the sample, its measurement noise);
* :class:`Stages`: the RK4 step's scratch (stage states and slopes, the
  stage's measured state and reference, a spare input).

The batch kernels' own inputs and outputs (one row per run) are
:class:`BatchRows` and :class:`BatchWrites`.

Built in Python (``Steps(float(dt), int(n), ...)``) the fields must have the
types given here: a bundle of other field types is another numba type and
compiles another copy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from .settings import SimSettings

__all__ = [
    "Vectors",
    "Steps",
    "Outputs",
    "Work",
    "Held",
    "Stages",
    "BatchRows",
    "BatchWrites",
    "steps_of",
]


class Vectors(NamedTuple):
    """What a run is: its parameter vectors and wind."""

    P: np.ndarray
    """(NP,) plant vector."""
    C: np.ndarray
    """(NC,) controller vector."""
    R: np.ndarray
    """(NR,) reference vector."""
    wind: np.ndarray
    """(n_w, 3) wind velocity samples every ``P[P_WDT]`` s (unused when that is 0)."""


class Steps(NamedTuple):
    """The time grid of a run and its tilt limit."""

    dt: float
    """Integration step (s)."""
    n_steps: int
    """Number of steps."""
    ctrl_every: int
    """Controller period, in steps."""
    rec_every: int
    """Record period, in steps."""
    tilt_limit: float
    """|phi| or |theta| at which the run ends (rad)."""


class Outputs(NamedTuple):
    """What a run writes, and the constants its online metrics use."""

    rec: np.ndarray
    """(REC_XC + nxc, n_rows) signal-major record; ``n_rows = 0``: nothing recorded."""
    met: np.ndarray
    """(NM,) metric vector (:mod:`quadblf.results.table`), or (0,): not measured."""
    bounds: np.ndarray
    """(12,) constraint bounds ``[lower (6), upper (6)]`` in AXES order."""
    tol: float
    """Convergence tolerance (m)."""
    steady_last: float
    """Final window of the steady U1 (s)."""


class Work(NamedTuple):
    """The work arrays of one run (:func:`quadblf.sim.kernel.work_arrays`)."""

    W: np.ndarray
    """(rows, width) the loop's state, stages and scratch, one row each."""
    buf: np.ndarray
    """(chunk, signals) the record's row-major chunk buffer."""
    acc: np.ndarray
    """(NA,) the online metrics' accumulators."""
    ring: np.ndarray
    """(2, n) the steady window's ring of ``(t, U1)``."""


class Held(NamedTuple):
    """What is held between controller samples (views of the run's work)."""

    u_cmd: np.ndarray
    """(4,) the commanded input ``[U1..U4]``."""
    u_app: np.ndarray
    """(4,) the input the plant receives (after rotor limits)."""
    w_held: np.ndarray
    """(4,) rotor speeds of the held command."""
    xcdot: np.ndarray
    """(NXC_MAX,) controller-state derivatives the law wrote at the sample."""
    diag: np.ndarray
    """(ND,) the law's diagnostics (the commanded attitude among them)."""
    noise: np.ndarray
    """(12,) the measurement noise drawn at the sample."""


class Stages(NamedTuple):
    """The RK4 step's scratch (views of the run's work)."""

    yt: np.ndarray
    """(NXP,) plant state at the next stage."""
    yct: np.ndarray
    """(NXC_MAX,) controller state at the next stage."""
    k1: np.ndarray
    """(NXP,) plant slopes of the four stages ..."""
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray
    c1: np.ndarray
    """(NXC_MAX,) ... and the controller states'."""
    c2: np.ndarray
    c3: np.ndarray
    c4: np.ndarray
    xm: np.ndarray
    """(12,) the stage's paper-form state."""
    r: np.ndarray
    """(NREF,) the stage's reference."""
    u: np.ndarray
    """(4,) a spare input (the law's output, unused at a stage)."""


class BatchRows(NamedTuple):
    """The inputs of a batch kernel, one row per run."""

    P: np.ndarray
    """(n, NP)"""
    C: np.ndarray
    """(n, NC)"""
    R: np.ndarray
    """(n, NR)"""
    Y0: np.ndarray
    """(n, NY) augmented initial states."""
    B: np.ndarray
    """(n, 12) constraint bounds."""
    WIND: np.ndarray
    """(n_fields, n_w, 3) the wind fields ..."""
    wind_index: np.ndarray
    """(n,) ... and each run's field (-1: none)."""


class BatchWrites(NamedTuple):
    """What a batch kernel writes, one row per run."""

    slot: np.ndarray
    """(n,) the run's slot in ``recs``, -1 if not recorded."""
    recs: np.ndarray
    """(n_slots, signals, n_rows) the records of the recorded runs."""
    met: np.ndarray
    """(n, NM) metric vectors."""
    n_rec: np.ndarray
    """(n,) rows recorded."""


def steps_of(settings: SimSettings) -> Steps:
    """The :class:`Steps` of a run with ``settings``, its fields of the kernels' types."""
    return Steps(
        float(settings.dt),
        int(settings.n_steps),
        int(settings.control_every),
        int(settings.record_every),
        float(settings.tilt_limit),
    )
