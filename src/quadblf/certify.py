"""How often the BLF's guarantee holds: sampled starts, violation counts, exact bounds.

Proposition 1 of the paper: for any start whose tracking errors lie strictly
inside the barriers, the BLF keeps every error inside its barrier (on the
model of eq. 2, without input limits). ``quadblf certify CONFIG.toml`` draws
N such *admissible* starts uniformly inside the barriers (and, separately, a
band just outside them), flies every controller of the file from the same
starts with the scenario's uncertainty, wind and noise draws, and reports for
each controller the number of runs that left a bound, the empirical rate, an
exact one-sided Clopper-Pearson upper bound on the true rate and the worst
margin. That is a statistical statement about the sampled distribution of
starts and draws, not a proof (``docs/certify.md``).

A certify file is a sweep file (:mod:`quadblf.sweep.spec`) with one more table::

    [certify]
    outside = true        # also a band just outside the barriers (default true)
    band = 0.1            # its width, a fraction of each bound (0 < band <= 1)
    confidence = 0.95     # of the one-sided upper bound
    keep = 3              # violating runs per controller kept as time series
    axes = ["theta", "z"] # the two start errors of the figure

The barriers are the file's ``[metrics] constraints`` (default: the paper's);
every BLF controller of the file flies them. Starts are sampled as tracking
errors ``e = actual - desired`` of the six axes (phi, theta, psi, z, x, y);
positions and yaw are the reference's at t = 0 plus the error, roll and pitch
the controller's own desired attitude at the start plus the error (a fixed
point: the desired attitude depends on the tilt through ``U1``), so every
controller starts with the same errors. Velocities and rates come from the
file's ``[initial_state]`` (default zero); its position and angle entries are
refused (the sampler sets them).

Runs are drawn, chunked, saved, resumed and repaired by the sweep machinery
(:func:`quadblf.sweep.run.run_sweep`), the inside and outside bands in
folders ``inside/`` and ``outside/`` of the output.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from . import _layout as L
from ._names import AXES, AXIS_UNITS, STATE_NAMES
from .control.blf import BLF
from .control.host import HostController
from .errors import ConfigError, check_int, check_range
from .model.constraints import Constraints
from .model.parameters import MAMBO
from .results.status import Status

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from .control import Controller
    from .references import Reference
    from .results.result import SimResult
    from .sweep.spec import SweepSpec

__all__ = [
    "CertifySpec",
    "CertifyResult",
    "certify",
    "check_certify_folders",
    "clopper_pearson_upper",
    "sample_errors",
    "start_states",
    "parse_certify",
    "load_certify",
    "certify_chunk",
    "summarize_certify",
    "plot_outcomes",
    "BANDS",
    "OUTCOMES",
]

BANDS = ("inside", "outside")
"""The two samples: starts strictly inside every barrier, and a band just outside one."""

STATE_OF_AXIS = {"phi": 0, "theta": 2, "psi": 4, "z": 6, "x": 8, "y": 10}
"""The paper-state index of each constrained axis's quantity."""

STREAM = {"inside": 1, "outside": 2}
"""Second spawn-key entry of a run's start stream (the sweep's draws use ``(i,)``)."""

OUTCOMES = ("kept", "left", "ended", "refused")
"""What a run's outcome can be: every error kept inside its bound to the end; a bound
left (a violation counted, or the BLF's run ended at its barrier); the run ended
early otherwise (tilt limit, non-finite state) without a bound left; the start refused
(a BLF start outside its barrier)."""

FIXED_POINT_TOL = 1e-12
"""Roll and pitch of a start agree with the desired attitude plus the error to this (rad)."""

FIXED_POINT_ITERATIONS = 100


# ---------------------------------------------------------------------------
# the statistics
# ---------------------------------------------------------------------------


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """Exact one-sided Clopper-Pearson upper bound on a rate from ``k`` events in ``n`` trials.

    The smallest ``p`` with ``P(X <= k | n, p) <= 1 - confidence``: the
    ``confidence`` quantile of ``Beta(k + 1, n - k)`` (1 when ``k = n``). For
    ``k = 0`` it is ``1 - (1 - confidence)^(1/n)``, about ``3/n`` at 95 %.

    Parameters
    ----------
    k : int
        Events (runs that left a bound), ``0 <= k <= n``.
    n : int
        Trials (runs), ``n >= 1``.
    confidence : float
        One-sided confidence level in (0, 1); default 0.95.

    Returns
    -------
    float
        The upper bound, in ``(0, 1]``.

    Raises
    ------
    ConfigError
        For ``n < 1``, ``k`` outside ``[0, n]`` or a confidence outside (0, 1).
    """
    from scipy.stats import beta

    n = check_int("n", n, 1)
    k = check_int("k", k, 0, n)
    c = check_range("confidence", confidence, 0.0, 1.0, low_open=True, high_open=True)
    if k == n:
        return 1.0
    return float(beta.ppf(c, k + 1, n - k))


# ---------------------------------------------------------------------------
# the starts
# ---------------------------------------------------------------------------


def _inward(e: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """A draw that fell on a bound (``u = 0``, or rounding) moved one ulp inwards."""
    e = np.where(e <= lo, np.nextafter(lo, 0.0), e)
    return np.where(e >= hi, np.nextafter(hi, 0.0), e)


def sample_errors(
    bounds: np.ndarray, rng: np.random.Generator, n: int, *, band: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``n`` start errors ``e = actual - desired`` for the six axes.

    Parameters
    ----------
    bounds : (6, 2) array
        ``[lower, upper]`` per axis in :data:`~quadblf.model.constraints.AXES` order,
        ``lower < 0 < upper`` (:meth:`Constraints.bounds`).
    rng : numpy.random.Generator
        The stream to draw from.
    n : int
        Number of starts.
    band : float, optional
        None: every error uniform and strictly inside ``(lower, upper)``.
        A width ``0 < band <= 1``: one axis, chosen uniformly, and one side of
        it, chosen with even odds, lie just outside, at ``bound * (1 + band * v)``
        with ``v`` uniform in ``(0, 1]`` (strictly beyond the bound, by at most
        ``band`` of it); the other axes are drawn inside as without a band.

    Returns
    -------
    errors : (n, 6) array
        The start errors (rad, m).
    outside_axis : (n,) int array
        The axis set outside its barrier, -1 where none.
    """
    b = np.asarray(bounds, dtype=float)
    if b.shape != (6, 2) or not np.all(b[:, 0] < 0.0) or not np.all(b[:, 1] > 0.0):
        raise ConfigError(
            "bounds", b.tolist(), "a (6, 2) array of [lower, upper], lower < 0 < upper"
        )
    n = check_int("n", n, 0)
    lo, hi = b[:, 0], b[:, 1]
    e = _inward(lo + (hi - lo) * rng.random((n, 6)), lo, hi)
    axis = np.full(n, -1, dtype=np.int64)
    if band is None:
        return e, axis
    band = check_range("band", band, 0.0, 1.0, low_open=True)
    axis = rng.integers(0, 6, n)
    upper_side = rng.random(n) < 0.5
    v = 1.0 - rng.random(n)  # in (0, 1]
    edge = np.where(upper_side, hi[axis], lo[axis])
    e[np.arange(n), axis] = edge * (1.0 + band * v)
    return e, axis


def _attitude_free(controller: Controller) -> Controller:
    """The controller with its attitude barriers (not its desired attitude) out of the way.

    A BLF's desired roll and pitch come from its position loop, which the
    attitude barriers do not enter; but its law returns before writing them
    when an attitude error is beyond its barrier, as during the fixed point.
    """
    if not isinstance(controller, BLF):
        return controller
    wide = controller.constraints.to_dict()
    for a in ("phi", "theta", "psi"):
        wide[a] = 1e6
    return dataclasses.replace(controller, constraints=Constraints.from_dict(wide))


def start_states(
    controller: Controller,
    reference: Reference,
    errors: np.ndarray,
    *,
    base: np.ndarray | None = None,
    vehicle: Any = MAMBO,
    t0: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Paper-form initial states whose tracking errors for ``controller`` are ``errors``.

    Position and yaw: the reference's at ``t0`` plus the error. Roll and
    pitch: the controller's desired attitude at the start (diagnostics
    ``phi_d``, ``theta_d``, as its first sample computes them) plus the
    error, a fixed point (the desired attitude depends on the tilt through
    ``U1``) solved to :data:`FIXED_POINT_TOL` (:func:`_fixed_point`). A BLF start with a
    position error on or beyond its barrier has no desired attitude (its law
    is undefined there; such a start is refused anyway): roll and pitch are
    then the errors about level.

    Parameters
    ----------
    controller : Controller
    reference : Reference
    errors : (n, 6) array
        ``e = actual - desired`` in AXES order.
    base : (n, 12) or (12,) array, optional
        The other states (velocities, rates); default zero.
    vehicle : VehicleParams
        What the controller is packed with (it keeps its own nominal model).
    t0 : float

    Returns
    -------
    x0 : (n, 12) array
    converged : (n,) bool array
        False where the iteration did not settle (the start is then run as
        it stands, and its actual errors differ from ``errors``).
    """
    if isinstance(controller, HostController):
        if controller.inner is not None:  # a filter's desired attitude is its inner's
            return start_states(
                controller.inner, reference, errors, base=base, vehicle=vehicle, t0=t0
            )
        return _host_start_states(controller, reference, errors, base, vehicle, t0)
    errors, x0, r = _positioned(reference, errors, base, t0)
    n = errors.shape[0]
    ctrl = _attitude_free(controller)
    C = ctrl.pack(vehicle)
    R = reference.pack()
    start = type(ctrl).kernels().start
    extra = ctrl.extra_initial_state(vehicle)
    nxc = ctrl.n_filter_states + extra.size
    u = np.empty(4)
    xcdot = np.empty(max(nxc, 1))
    diag = np.empty(L.ND)
    converged = np.zeros(n, dtype=bool)

    def desired(x: np.ndarray, p: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """The desired (roll, pitch) at the start tilted to ``p + e``; None beyond a barrier."""
        x[0] = p[0] + e[0]
        x[2] = p[1] + e[1]
        xc = np.concatenate([np.zeros(ctrl.n_filter_states), extra]) if nxc else np.zeros(1)
        code, _, _ = start(C, R, x, float(t0), xc, r, u, xcdot, diag)
        if code == L.CODE_BARRIER:  # a position error beyond a BLF barrier
            return None
        return np.array([diag[L.D_PHI_D], diag[L.D_THETA_D]])

    for i in range(n):

        def at(p: np.ndarray, i: int = i) -> np.ndarray | None:
            return desired(x0[i], p, errors[i])

        converged[i] = _fixed_point(at, x0[i], errors[i])
    return x0, converged


def _positioned(
    reference: Reference, errors: np.ndarray, base: np.ndarray | None, t0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The errors as an ``(n, 6)`` array, the start states with position and yaw set (the
    reference's at ``t0`` plus the error; the rest ``base``), and the reference sample."""
    from .references import reference_kernel

    errors = np.atleast_2d(np.asarray(errors, dtype=float))
    x0 = np.zeros((errors.shape[0], L.NX))
    if base is not None:
        x0[:] = np.asarray(base, dtype=float)
    r = np.empty(L.NREF)
    reference_kernel(reference.pack(), float(t0), r)
    for a, ref_slot in (("psi", L.REF_PSI), ("z", L.REF_Z), ("x", L.REF_X), ("y", L.REF_Y)):
        x0[:, STATE_OF_AXIS[a]] = r[ref_slot] + errors[:, AXES.index(a)]
    return errors, x0, r


def _host_start_states(
    controller: HostController,
    reference: Reference,
    errors: np.ndarray,
    base: np.ndarray | None,
    vehicle: Any,
    t0: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`start_states` of a host controller without an inner one: roll and pitch
    about its :meth:`~quadblf.control.host.HostController.start_attitude`, which does
    not depend on the tilt (no fixed point to solve)."""
    errors, x0, _ = _positioned(reference, errors, base, t0)
    phi_d, theta_d = controller.start_attitude(reference, vehicle, t0)
    x0[:, STATE_OF_AXIS["phi"]] = phi_d + errors[:, AXES.index("phi")]
    x0[:, STATE_OF_AXIS["theta"]] = theta_d + errors[:, AXES.index("theta")]
    return x0, np.ones(errors.shape[0], dtype=bool)


def _fixed_point(
    F: Callable[[np.ndarray], np.ndarray | None], x: np.ndarray, e: np.ndarray
) -> bool:
    """Solve ``p = F(p)`` for the desired attitude ``p``; leave ``x`` tilted to ``p + e``.

    Plain iteration can cycle (a steep tilt lowers the commanded tilt through
    ``U1``), so each step is a Newton step on ``F(p) - p`` (forward-difference
    Jacobian), replaced by a damped step ``p + lam (F(p) - p)`` (``lam`` halved
    each time) where Newton does not lower the residual. Converged only if
    ``|F(p) - p| <= FIXED_POINT_TOL`` within :data:`FIXED_POINT_ITERATIONS` steps.
    """
    p = np.zeros(2)
    f = F(p)
    if f is None:  # the BLF's position loop is undefined here: level plus the error
        x[0], x[2] = e[0], e[1]
        return True
    lam = 1.0
    res = float(np.max(np.abs(f - p)))
    for _ in range(FIXED_POINT_ITERATIONS):
        if res <= FIXED_POINT_TOL:
            break
        # Newton on G(p) = F(p) - p with a forward-difference Jacobian
        g = f - p
        h = 1e-7
        J = np.empty((2, 2))
        for k in range(2):
            dp = p.copy()
            dp[k] += h
            fk = F(dp)
            if fk is None:
                return False
            J[:, k] = ((fk - dp) - g) / h
        cand = None
        if np.all(np.isfinite(J)) and abs(np.linalg.det(J)) > 1e-12:
            cand = p - np.linalg.solve(J, g)
        if cand is None or not np.all(np.isfinite(cand)):
            cand = p + lam * g
        fc = F(cand)
        if fc is None:
            return False
        rc = float(np.max(np.abs(fc - cand)))
        if rc >= res:  # Newton did not help: a damped step instead
            lam = max(lam * 0.5, 1e-6)
            cand = p + lam * g
            fc = F(cand)
            if fc is None:
                return False
            rc = float(np.max(np.abs(fc - cand)))
        p, f, res = cand, fc, rc
    F(p)  # leave x tilted to p + e
    return res <= FIXED_POINT_TOL


# ---------------------------------------------------------------------------
# the file
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CertifySpec:
    """A validated certify file: a sweep and the ``[certify]`` settings.

    Attributes
    ----------
    sweep : SweepSpec
        The scenario, controllers (BLF barriers set to ``constraints``), draws.
    outside : bool
        Also the band just outside the barriers.
    band : float
        Its width, a fraction of each bound.
    confidence : float
        Of the one-sided upper bounds.
    keep : int
        Violating runs per controller kept as time series.
    axes : tuple of str
        The two start errors of the outcome figure.
    source : dict
        The parsed file.
    """

    sweep: SweepSpec
    outside: bool = True
    band: float = 0.1
    confidence: float = 0.95
    keep: int = 3
    axes: tuple[str, str] = ("theta", "z")
    source: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def constraints(self) -> Constraints:
        """The barriers the starts are sampled in and every run is measured against."""
        return self.sweep.constraints

    @property
    def bands(self) -> tuple[str, ...]:
        """The samples drawn: ``("inside",)`` or ``("inside", "outside")``."""
        return BANDS if self.outside else BANDS[:1]

    def band_spec(self, band: str) -> SweepSpec:
        """The sweep that runs one band (its ``source`` names the band: its own fingerprint)."""
        return dataclasses.replace(self.sweep, source={"certify_band": band, "file": self.source})


CERTIFY_KEYS = ("outside", "band", "confidence", "keep", "axes")


def parse_certify(
    data: Mapping[str, Any], *, runs: int | None = None, seed: int | None = None
) -> CertifySpec:
    """Validate a parsed certify file (the module docstring); ``runs``, ``seed`` override.

    Raises
    ------
    ConfigError
        One line naming the field and what it allows.
    """
    from .sweep.spec import parse_sweep

    if not isinstance(data, Mapping):
        raise ConfigError("certify file", data, "a TOML table")
    rest = dict(data)
    table = rest.pop("certify", {})
    if not isinstance(table, Mapping):
        raise ConfigError("certify", table, "a table")
    for key, value in table.items():
        if key not in CERTIFY_KEYS:
            raise ConfigError(f"certify.{key}", value, "one of " + ", ".join(CERTIFY_KEYS))
    init = rest.get("initial_state", {})
    if isinstance(init, Mapping):
        for key, value in init.items():
            if key in STATE_OF_AXIS:
                raise ConfigError(
                    f"initial_state.{key}",
                    value,
                    "a velocity or rate (positions and angles are the sampled start errors): "
                    + ", ".join(s for s in STATE_NAMES if s not in STATE_OF_AXIS),
                )
    outside = table.get("outside", True)
    if not isinstance(outside, bool):
        raise ConfigError("certify.outside", outside, "true or false")
    # both bands' runs, and their table, bounded as a sweep's work is (issue 30)
    sweep = parse_sweep(rest, runs=runs, seed=seed, bands=2 if outside else 1)
    band = check_range("certify.band", table.get("band", 0.1), 0.0, 1.0, low_open=True)
    confidence = check_range(
        "certify.confidence",
        table.get("confidence", 0.95),
        0.0,
        1.0,
        low_open=True,
        high_open=True,
    )
    keep = check_int("certify.keep", table.get("keep", 3), 0, 100)
    axes = table.get("axes", ["theta", "z"])
    if (
        not isinstance(axes, list | tuple)
        or len(axes) != 2
        or any(a not in AXES for a in axes)
        or axes[0] == axes[1]
    ):
        raise ConfigError("certify.axes", axes, "two different axes among " + ", ".join(AXES))
    # one set of barriers: the evaluation bounds, which every BLF of the file flies
    entries = []
    listed = rest.get("controllers", [])
    for i, entry in enumerate(sweep.controllers):
        ctrl = entry.controller
        if isinstance(ctrl, BLF):
            own = listed[i].get("constraints") if isinstance(listed[i], Mapping) else None
            if own is not None and ctrl.constraints != sweep.constraints:
                raise ConfigError(
                    f"controllers[{i}].constraints",
                    own,
                    "none (certify's barriers are [metrics] constraints, for every controller)",
                )
            ctrl = dataclasses.replace(ctrl, constraints=sweep.constraints)
        entries.append(dataclasses.replace(entry, controller=ctrl))
    sweep = dataclasses.replace(sweep, controllers=tuple(entries))
    return CertifySpec(
        sweep=sweep,
        outside=outside,
        band=band,
        confidence=confidence,
        keep=keep,
        axes=(str(axes[0]), str(axes[1])),
        source=dict(data),
    )


def load_certify(
    path: str | Path, *, runs: int | None = None, seed: int | None = None
) -> CertifySpec:
    """Read and validate a certify file (``ConfigError`` with one line on any problem)."""
    from .config import read_toml

    return parse_certify(read_toml(path, field="certify"), runs=runs, seed=seed)


# ---------------------------------------------------------------------------
# the runs
# ---------------------------------------------------------------------------


def _run_errors(spec: CertifySpec, band: str, i: int) -> tuple[np.ndarray, int]:
    """Run ``i``'s start errors: its own stream, ``SeedSequence(seed, spawn_key=(i, 1 or 2))``."""
    rng = np.random.default_rng(
        np.random.SeedSequence(entropy=spec.sweep.seed, spawn_key=(int(i), STREAM[band]))
    )
    e, axis = sample_errors(
        spec.constraints.bounds(), rng, 1, band=spec.band if band == "outside" else None
    )
    return e[0], int(axis[0])


def _chunk_inputs(
    spec: CertifySpec, band: str, indices: Sequence[int]
) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray, np.ndarray]:
    """Draws (the sweep's), start errors, outside axes and base states of runs ``indices``."""
    from .sweep.run import draw_run

    draws = [draw_run(spec.sweep, i) for i in indices]
    errs = [_run_errors(spec, band, i) for i in indices]
    e = np.array([x[0] for x in errs]).reshape(len(indices), 6)
    axis = np.array([x[1] for x in errs], dtype=np.int64)
    base = np.zeros((len(indices), L.NX))
    for name, _ in spec.sweep.initial_state:
        base[:, STATE_NAMES.index(name)] = [d[f"x0_{name}"] for d in draws]
    return draws, e, axis, base


def _all_states(spec: SweepSpec) -> SweepSpec:
    """The sweep with every state in its initial-state list (the draws carry all twelve)."""
    from .sweep.spec import Distribution

    zero = Distribution("constant", (0.0,))
    return dataclasses.replace(spec, initial_state=tuple((s, zero) for s in STATE_NAMES))


def certify_chunk(
    source: dict[str, Any],
    runs: int,
    seed: int,
    indices: Sequence[int],
    threads: int | None = None,
    backend: str = "cpu",
) -> pd.DataFrame:
    """Simulate runs ``indices`` of one band for every controller; one row per (run, controller).

    The chunk function of :func:`quadblf.sweep.run.run_sweep` for certify
    (``source``: ``{"certify_band": band, "file": parsed file}``). Columns: the
    sweep's draws, ``band``, ``e0_<axis>`` (the sampled start errors),
    ``outside_axis``, ``x0_<state>`` (this controller's start), ``start_settled``
    (the fixed point converged), every sweep metric, ``left``, ``outcome``
    (one of :data:`OUTCOMES`) and ``peak_ratio`` (largest ``|e|/bound`` over the axes).
    """
    from .sweep.batch_runs import chunk_winds
    from .sweep.run import RESULT_KEYS

    band = source["certify_band"]
    spec = parse_certify(source["file"], runs=runs, seed=seed)
    sweep = _all_states(spec.sweep)
    draws, e, axis, base = _chunk_inputs(spec, band, indices)
    winds = chunk_winds(spec.sweep, draws)
    frames = []
    for entry in sweep.controllers:
        vehicles = [
            MAMBO.with_errors(**{k[4:]: v for k, v in d.items() if k.startswith("unc_")})
            for d in draws
        ]
        x0 = np.empty((len(indices), L.NX))
        settled = np.empty(len(indices), dtype=bool)
        for j in range(len(indices)):
            x0[j : j + 1], settled[j : j + 1] = start_states(
                entry.controller, sweep.reference, e[j : j + 1], base=base[j], vehicle=vehicles[j]
            )
        run_draws = [
            {**d, **{f"x0_{s}": float(x0[j, k]) for k, s in enumerate(STATE_NAMES)}}
            for j, d in enumerate(draws)
        ]
        metrics = _metrics(sweep, entry.controller, run_draws, x0, threads, winds, backend)
        head = pd.DataFrame(
            [
                {
                    "run": int(i),
                    "controller": entry.name,
                    "band": band,
                    **{f"e0_{a}": float(e[j, k]) for k, a in enumerate(AXES)},
                    "outside_axis": AXES[axis[j]] if axis[j] >= 0 else "",
                    "start_settled": bool(settled[j]),
                    **run_draws[j],
                }
                for j, i in enumerate(indices)
            ]
        )
        frames.append(pd.concat([head, metrics.reset_index(drop=True)], axis=1))
    out = pd.concat(frames, ignore_index=True)
    _outcomes(out)
    return out.sort_values(list(RESULT_KEYS), kind="stable").reset_index(drop=True)


def _metrics(
    sweep: SweepSpec,
    controller: Controller,
    draws: list[dict[str, Any]],
    x0: np.ndarray,
    threads: int | None,
    winds: np.ndarray | None,
    backend: str,
) -> pd.DataFrame:
    """The sweep's metrics of each start; a start tilted to the tilt limit is not flown.

    Such a start (roll or pitch, the desired attitude plus the error, at or beyond
    ``simulation.tilt_limit``: possible only with attitude barriers wider than the
    default's) is a row with status ``tilt_limit`` at t = 0: it ended early.
    """
    from .sweep.batch_runs import METRIC_COLUMNS, _refused, metrics_for_scenarios

    tilted = np.maximum(np.abs(x0[:, 0]), np.abs(x0[:, 2])) >= sweep.settings.tilt_limit
    fly = np.nonzero(~tilted)[0]
    rows = pd.DataFrame(index=range(len(draws)), columns=list(METRIC_COLUMNS), dtype=object)
    if fly.size:
        (flown,) = metrics_for_scenarios(
            [sweep],
            [controller],
            [draws[j] for j in fly],
            threads=threads,
            winds=[None if winds is None else winds[fly]],
            backend=backend,
        )[0]
        if not tilted.any():
            return flown
        rows.iloc[fly] = flown.to_numpy()
    for j in np.nonzero(tilted)[0]:
        row = _refused("phi" if abs(x0[j, 0]) >= sweep.settings.tilt_limit else "theta")
        row["status"] = Status.TILT_LIMIT.value
        rows.loc[int(j), list(METRIC_COLUMNS)] = [row[c] for c in METRIC_COLUMNS]
    return rows.infer_objects()


def _outcomes(df: pd.DataFrame) -> None:
    """Add ``left``, ``outcome`` and ``peak_ratio`` (in place).

    A bound is left where a violation is counted on any axis or the run ended
    at a barrier (``barrier_left``: the BLF stops there, so the sample beyond
    is never measured). A run that ended otherwise early (``tilt_limit``,
    ``non_finite``) with no bound left is ``ended``: it is not counted as
    leaving, and the conservative figures count it as well.
    """
    status = df["status"].astype(str)
    left = (df["violations"].fillna(0) > 0) | (status == Status.BARRIER_LEFT.value)
    refused = status == Status.REFUSED_START.value
    ended = ~left & ~refused & (status != Status.COMPLETED.value)
    df["left"] = left
    df["outcome"] = np.select([refused, left, ended], ["refused", "left", "ended"], "kept")
    ratios = df[[f"peak_ratio_{a}" for a in AXES]].to_numpy(dtype=float)
    df["peak_ratio"] = np.where(
        np.all(np.isnan(ratios), axis=1),
        np.nan,
        np.nanmax(np.where(np.isnan(ratios), -np.inf, ratios), axis=1),
    )


# ---------------------------------------------------------------------------
# the summary
# ---------------------------------------------------------------------------

SUMMARY_COLUMNS = (
    "band",
    "controller",
    "runs",
    "refused",
    "flown",
    "unsettled",
    "left",
    "rate",
    "upper",
    "ended",
    "upper_with_ended",
    "worst_ratio",
    "worst_axis",
    "statuses",
)


def summarize_certify(
    table: pd.DataFrame, *, confidence: float = 0.95, order: Sequence[str] | None = None
) -> pd.DataFrame:
    """Per band and controller: runs, refused starts, bounds left, rate, upper bound, worst margin.

    ``flown`` = runs - refused; ``rate`` = left / flown; ``upper`` its exact
    one-sided Clopper-Pearson bound at ``confidence``; ``ended`` the runs that
    ended early otherwise (tilt limit, non-finite) without leaving a bound;
    ``upper_with_ended`` the bound counting those as failures too;
    ``worst_ratio`` the largest ``|e|/bound`` of any flown run and ``worst_axis``
    its axis; ``statuses`` the count of each status. Rows by band, then in
    ``order`` of the controllers (default: as they first appear).
    """
    names = list(dict.fromkeys(table["controller"])) if order is None else list(order)
    rows = []
    groups = table.groupby(["band", "controller"], sort=False)
    keys = [(b, c) for b in BANDS for c in names if (b, c) in groups.groups]
    for band, name in keys:
        g = groups.get_group((band, name))
        refused = int((g["outcome"] == "refused").sum())
        flown = len(g) - refused
        left = int(g["left"].sum())
        ended = int((g["outcome"] == "ended").sum())
        ratios = g.loc[g["outcome"] != "refused", [f"peak_ratio_{a}" for a in AXES]]
        if flown and ratios.notna().any().any():
            stacked = ratios.max()
            worst_axis = str(stacked.idxmax())[len("peak_ratio_") :]
            worst = float(stacked.max())
        else:
            worst_axis, worst = "", math.nan
        rows.append(
            {
                "band": band,
                "controller": name,
                "runs": len(g),
                "refused": refused,
                "flown": flown,
                "unsettled": int((~g["start_settled"].astype(bool)).sum()),
                "left": left,
                "rate": left / flown if flown else math.nan,
                "upper": clopper_pearson_upper(left, flown, confidence) if flown else math.nan,
                "ended": ended,
                "upper_with_ended": (
                    clopper_pearson_upper(left + ended, flown, confidence) if flown else math.nan
                ),
                "worst_ratio": worst,
                "worst_axis": worst_axis,
                "statuses": ", ".join(f"{s} {c}" for s, c in g["status"].value_counts().items()),
            }
        )
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def summary_markdown(summary: pd.DataFrame, *, confidence: float = 0.95, title: str = "") -> str:
    """The summary as a Markdown table (with a line saying what the columns mean)."""
    pct = f"{100 * confidence:g} %"
    head = (
        f"| band | controller | runs | refused | left a bound | rate | {pct} upper bound "
        f"| ended early | {pct} bound, ended counted | worst \\|e\\|/bound |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in summary.to_dict("records"):
        w = float(r["worst_ratio"])
        worst = "" if not math.isfinite(w) else f"{w:.3f} ({r['worst_axis']})"
        lines.append(
            f"| {r['band']} | {r['controller']} | {r['runs']} | {r['refused']} | {r['left']} | "
            f"{_num(r['rate'])} | {_num(r['upper'])} | {r['ended']} | "
            f"{_num(r['upper_with_ended'])} | {worst} |"
        )
    text = (f"# {title}\n\n" if title else "") + head + "\n".join(lines) + "\n"
    return text + (
        "\nleft a bound: a violation counted on any axis, or the BLF's run ended at its "
        "barrier; rate = left / (runs - refused); upper bound: exact one-sided "
        "Clopper-Pearson; ended early: tilt limit or non-finite state, no bound left.\n"
    )


def _num(v: Any) -> str:
    v = float(v)
    return "" if not math.isfinite(v) else f"{v:.3g}"


# ---------------------------------------------------------------------------
# the figure and the kept runs
# ---------------------------------------------------------------------------

_STYLE = {
    "kept": ("tab:green", "o", 4, 0.35),
    "left": ("tab:red", "x", 18, 0.9),
    "ended": ("tab:purple", "^", 14, 0.9),
    "refused": ("tab:gray", "d", 6, 0.4),
}


def plot_outcomes(
    table: pd.DataFrame, constraints: Constraints, axes: tuple[str, str] = ("theta", "z")
) -> Figure:
    """Outcome of every start over two of its errors, one panel per controller, barriers drawn.

    Parameters
    ----------
    table : DataFrame
        A certify table (:attr:`CertifyResult.table`): ``e0_<axis>``, ``outcome``.
    constraints : Constraints
        The barriers (drawn as a dashed rectangle).
    axes : (str, str)
        The start errors on the horizontal and vertical axes.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    names = list(dict.fromkeys(table["controller"]))
    fig = Figure(figsize=(4.2 * max(len(names), 1), 4.0), layout="constrained")
    panels = fig.subplots(1, max(len(names), 1), squeeze=False)[0]
    b = constraints.bounds()
    ia, ib = AXES.index(axes[0]), AXES.index(axes[1])
    for ax, name in zip(panels, names, strict=False):
        g = table[table["controller"] == name]
        for outcome in OUTCOMES:
            sel = g[g["outcome"] == outcome]
            if sel.empty:
                continue
            color, marker, size, alpha = _STYLE[outcome]
            ax.scatter(
                sel[f"e0_{axes[0]}"],
                sel[f"e0_{axes[1]}"],
                s=size,
                c=color,
                marker=marker,
                alpha=alpha,
                linewidths=1.0 if marker == "x" else 0.0,
                label=f"{outcome} ({len(sel)})",
            )
        x0, x1 = b[ia]
        y0, y1 = b[ib]
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k--", lw=1.0, label="barrier")
        ax.set_title(name)
        ax.set_xlabel(f"initial e_{axes[0]} ({AXIS_UNITS[axes[0]]})")
        ax.set_ylabel(f"initial e_{axes[1]} ({AXIS_UNITS[axes[1]]})")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Where the bounds are left: outcome over the start errors")
    return fig


def kept_runs(spec: CertifySpec, table: pd.DataFrame) -> dict[tuple[str, int], SimResult]:
    """Time series of the first ``spec.keep`` inside-band runs per controller that left a bound.

    The runs are flown again, recorded (bit for bit the batch's runs: the same
    inputs and kernel), every 10 steps.

    Returns
    -------
    dict
        ``(controller, run) -> SimResult``.
    """
    from .model.disturbances import WIND_DT
    from .sim.batch import BatchInputs, Run, pack_runs, simulate_arrays, simulate_host_runs
    from .sweep.batch_runs import _plant, _run_wind, chunk_winds

    out: dict[tuple[str, int], SimResult] = {}
    if spec.keep == 0:
        return out
    sweep = spec.sweep
    inside = table[(table["band"] == "inside") & table["left"]]
    for entry in sweep.controllers:
        rows = inside[inside["controller"] == entry.name].sort_values("run").head(spec.keep)
        if rows.empty:
            continue
        draws = [{str(k): v for k, v in r.items()} for r in rows.to_dict("records")]
        runs = [
            Run(
                entry.controller,
                sweep.reference,
                MAMBO.with_errors(**{k[4:]: v for k, v in d.items() if k.startswith("unc_")}),
                _plant(sweep, d),
                np.array([d[f"x0_{s}"] for s in STATE_NAMES]),
            )
            for d in draws
        ]
        wind = chunk_winds(sweep, draws)
        if isinstance(entry.controller, HostController):
            batch = simulate_host_runs(
                runs,
                winds=[_run_wind(wind, k, r.plant) for k, r in enumerate(runs)],
                settings=sweep.settings,
                tol=sweep.convergence_tol,
                record="all",
                record_every=10,
                constraints=sweep.constraints,
            )
            for k, d in enumerate(draws):
                out[(entry.name, int(d["run"]))] = batch.result(k)
            continue
        packed = pack_runs(runs, constraints=sweep.constraints)
        P = packed.P.copy()
        if wind is not None:
            P[:, L.P_WDT] = WIND_DT
        inputs = BatchInputs(
            P=P, C=packed.C, R=packed.R, y0=packed.y0, bounds=packed.bounds, wind=wind
        )
        batch = simulate_arrays(
            inputs,
            settings=sweep.settings,
            tol=sweep.convergence_tol,
            record="all",
            record_every=10,
            runs=runs,
        )
        for k, d in enumerate(draws):
            out[(entry.name, int(d["run"]))] = batch.result(k)
    return out


# ---------------------------------------------------------------------------
# the whole
# ---------------------------------------------------------------------------


@dataclass
class CertifyResult:
    """What :func:`certify` measured.

    Attributes
    ----------
    spec : CertifySpec
    table : DataFrame
        One row per (band, run, controller) (:func:`certify_chunk`'s columns).
    summary : DataFrame
        :func:`summarize_certify` of the table.
    series : dict
        ``(controller, run) -> SimResult`` of the first violating runs kept.
    """

    spec: CertifySpec
    table: pd.DataFrame
    summary: pd.DataFrame
    series: dict[tuple[str, int], SimResult] = field(default_factory=dict)

    def to_dataframe(self) -> pd.DataFrame:
        """The summary: one row per band and controller (:data:`SUMMARY_COLUMNS`)."""
        return self.summary.copy()

    def figure(self) -> Figure:
        """:func:`plot_outcomes` over the spec's two axes, both bands."""
        return plot_outcomes(self.table, self.spec.constraints, self.spec.axes)

    def markdown(self, title: str = "") -> str:
        """The summary as Markdown (:func:`summary_markdown`)."""
        return summary_markdown(self.summary, confidence=self.spec.confidence, title=title)


def check_certify_folders(spec: CertifySpec, out: Path) -> None:
    """Refuse, before anything is written, a symbolic link (or a file) planted at a
    folder certify writes into: a band's (``inside``, ``outside``), ``figures``, ``series``.

    Raises
    ------
    OutputFolderError
        Naming the link (issue 30: a link at ``OUT/inside`` took the band's chunks
        and table outside ``--out``).
    """
    from .files import check_folders

    check_folders(out, [*spec.bands, "figures", "series"])


def certify(
    spec: CertifySpec | Mapping[str, Any] | str | Path,
    out: str | Path | None = None,
    *,
    runs: int | None = None,
    seed: int | None = None,
    resume: bool = False,
    scheduler: str | None = None,
    backend: str = "cpu",
    progress: bool = False,
    stop_after: int | None = None,
) -> CertifyResult:
    """Sample starts inside (and just outside) the barriers, fly every controller, count.

    Parameters
    ----------
    spec : CertifySpec, mapping or path
        A parsed spec, the data of a certify file, or its path.
    out : path, optional
        Output folder: ``inside/`` and ``outside/`` (sweep folders: chunks,
        ``sweep.json``, ``results.parquet``), then ``certify.parquet`` (every
        run), ``summary.md``, ``summary.csv``, ``certify.json``,
        ``figures/outcomes.png`` and ``series/<controller>-run<i>.parquet``,
        each written atomically. Default: a temporary folder, removed.
    runs, seed : int, optional
        Override the file's (with a mapping or a path).
    resume : bool
        Finish an interrupted certify in ``out`` (as ``quadblf sweep --resume``).
    scheduler, backend
        As :func:`quadblf.sweep.run.run_sweep`.
    progress : bool
        A progress line on stderr.
    stop_after : int, optional
        Stop (as if interrupted) after this many chunks: for tests.

    Returns
    -------
    CertifyResult

    Raises
    ------
    ConfigError
        A bad file or option, before anything runs.
    KeyboardInterrupt
        After writing the chunks finished so far.
    """
    import tempfile

    from .files import ensure_dir, write_json, write_text_atomic
    from .sweep.run import _write_parquet_atomic, check_resumable, run_sweep

    if isinstance(spec, str | Path):
        spec = load_certify(spec, runs=runs, seed=seed)
    elif isinstance(spec, Mapping):
        spec = parse_certify(spec, runs=runs, seed=seed)
    elif not isinstance(spec, CertifySpec):
        raise ConfigError("spec", spec, "a CertifySpec, the data of a certify file, or its path")
    temp = None
    if out is None:
        temp = tempfile.TemporaryDirectory(prefix="quadblf-certify-")
        out = temp.name
    out = Path(out)
    check_certify_folders(spec, out)
    for band in spec.bands:  # refuse a folder that cannot be resumed before anything runs
        check_resumable(spec.band_spec(band), out / band, resume=resume, backend=backend)
    try:
        tables = []
        for band in spec.bands:
            ensure_dir(out / band, root=out)  # never through a link planted there
            tables.append(
                run_sweep(
                    spec.band_spec(band),
                    out / band,
                    scheduler=scheduler,
                    resume=resume,
                    progress=progress,
                    stop_after=stop_after,
                    backend=backend,
                    chunk=certify_chunk,
                )
            )
        table = pd.concat(tables, ignore_index=True)
        order = [c.name for c in spec.sweep.controllers]
        summary = summarize_certify(table, confidence=spec.confidence, order=order)
        result = CertifyResult(spec, table, summary, kept_runs(spec, table))
        _write_parquet_atomic(table, out / "certify.parquet")
        write_text_atomic(out / "summary.md", result.markdown(title="How often the bounds hold"))
        write_text_atomic(out / "summary.csv", summary.to_csv(index=False))
        write_json(
            out / "certify.json",
            {
                "runs": spec.sweep.runs,
                "seed": spec.sweep.seed,
                "confidence": spec.confidence,
                "bounds": spec.constraints.to_dict(),
                "summary": summary.to_dict("records"),
                "kept": [f"{c}-run{i}" for c, i in result.series],
            },
        )
        _write_outputs(result, out)
    finally:
        if temp is not None:
            temp.cleanup()
    return result


def _write_outputs(result: CertifyResult, out: Path) -> None:
    """The figure and the kept runs' time series (atomic writes, no links followed)."""
    from .files import ensure_dir, write_figure
    from .sweep.run import _write_parquet_atomic

    figs = ensure_dir(out / "figures", root=out)
    fig = result.figure()
    write_figure(fig, figs / "outcomes.png", dpi=150)
    if result.series:
        series = ensure_dir(out / "series", root=out)
        for (name, run), res in result.series.items():
            safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
            _write_parquet_atomic(res.to_dataframe(), series / f"{safe}-run{run}.parquet")
