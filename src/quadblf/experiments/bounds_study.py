"""The study's section "Keeping inside the bounds" (issue 28): BLF, MPC and CBF filters.

The standard ways to track while keeping inside stated bounds, on the same bounds
(the paper's, section 7.3) and the same scenarios as the paper's study:

* the BLF (its paper gains on the model as printed, its ``mambo`` gains with the
  rotor limits);
* nonlinear MPC (:class:`~quadblf.control.MPC`: the bounds as state constraints,
  the rotor limits as input bounds);
* a CBF safety filter (:class:`~quadblf.control.CBF`) over backstepping and over PID;
* backstepping and PID alone, which promise nothing, for reference.

Each flies the paper scenario (no rotor limits) and the real Mambo with rotor limits
(``nominal`` runs), the Mambo again with its gains tuned with the section's budget
(``tuned``: :data:`TUNED_FILE`), and, on the Mambo, ``draws`` perturbed scenarios with
the same draws for every method: a mass error of up to +-30 % (the controllers keep Table I's mass),
Dryden wind with a gust, and measurement noise. :func:`run_bounds_study` writes the rows
into ``OUT/bounds/<variant>/runs.csv`` (and each nominal run's largest |e|/bound over
time, every 20 ms, into ``margins.csv``); :func:`bounds_section` reads them back (so
``quadblf plot`` rebuilds it), writes ``tables/bounds.{md,csv}`` and gives the report its section.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .columns import html_table, markdown_table, number_cell

__all__ = [
    "TITLE",
    "BOUNDS_DRAWS",
    "METHODS",
    "bounds_tasks",
    "run_bounds_study",
    "bounds_rows",
    "bounds_section",
]

TITLE = "Keeping inside the bounds"
"""The section's title (report.html, tables/bounds.md)."""

BOUNDS_DRAWS = 4
"""Perturbed Mambo scenarios in ``quadblf reproduce`` (``--bounds-draws``): each draw is
one 30-s run of every method (the MPC's about 15 s of one core), so 4 draws add about a
minute on two cores; ``--bounds-draws 50`` for a comparison worth its statistics."""

METHODS = ("blf", "mpc", "cbf (backstepping)", "cbf (pid)", "backstepping", "pid")
"""The methods of the section, in its order."""

DRAW_SEED = 28
"""Seed of the perturbed scenarios (draw ``i`` uses ``DRAW_SEED + i``)."""

NOISE = {
    "phi": 0.002, "theta": 0.002, "psi": 0.002, "phi_dot": 0.01, "theta_dot": 0.01,
    "psi_dot": 0.01, "x": 0.005, "y": 0.005, "z": 0.005, "x_dot": 0.01, "y_dot": 0.01,
    "z_dot": 0.01,
}  # fmt: skip
"""Standard deviations of the measurement noise of a draw (rad, rad/s, m, m/s): those of
``examples/sweep_robustness.toml``."""

DRAG_AREA = 0.008
"""C_D A of the Mambo (m^2), an assumption (as in ``examples/sweep_robustness.toml``)."""


TUNED = "tuned"
"""The case of the section's methods flown with their equal-budget presets (the real Mambo
with rotor limits, nominal): :data:`TUNED_FILE`."""

TUNED_FILE = "examples/tune_bounds.toml"
"""Where the tuned presets come from (``quadblf/experiments/bounds_tuned/*.toml``, one per
method; the CBF filter over PID from ``examples/tune_bounds_cbf_pid.toml``):
``tools/install_bounds_presets.py`` copies them in."""


def tuned_file_name(method: str) -> str:
    """The package-data file of ``method``'s tuned preset: ``blf.toml``,
    ``cbf-backstepping.toml``, ..."""
    return method.replace(" (", "-").rstrip(")") + ".toml"


def _tuned_resource(method: str) -> Any:
    from importlib import resources

    return resources.files("quadblf.experiments") / "bounds_tuned" / tuned_file_name(method)


def tuned_gains(method: str) -> Any:
    """``method``'s gains tuned with the section's budget (package data).

    For a CBF filter, the filter's gains (its inner controller keeps its default
    preset, as in the tuning).
    """
    from importlib import resources

    from ..config import load_preset_file
    from ..control import registry

    name = "cbf" if method.startswith("cbf") else method
    f = _tuned_resource(method)
    with resources.as_file(f) as path:
        return load_preset_file(path, registry.get(name), field=f"bounds_tuned/{f.name}")


def tuned_budget(method: str) -> str:
    """The budget line of ``method``'s tuned preset file (``cma, 24 evaluations, seed 1``)."""
    first = _tuned_resource(method).read_text(encoding="utf-8").splitlines()[0]
    return first.split(": ", 1)[1] if ": " in first else first


def _controller(method: str, variant: str, designed_on_table_i: bool, tuned: bool = False) -> Any:
    from ..control import BLF, BLF_MAMBO_GAINS, CBF, MPC, PID, Backstepping
    from ..model.parameters import MAMBO

    nominal = MAMBO if designed_on_table_i else None
    if tuned:  # the equal-budget presets, designed on Table I like the tuning's
        g = tuned_gains(method)
        if method == "cbf (backstepping)":
            return CBF(gains=g, inner=Backstepping(nominal=MAMBO), nominal=MAMBO)
        if method == "cbf (pid)":
            return CBF(gains=g, inner=PID(nominal=MAMBO), nominal=MAMBO)
        cls = {"blf": BLF, "mpc": MPC, "backstepping": Backstepping, "pid": PID}[method]
        return cls(gains=g, nominal=MAMBO)
    if method == "blf":
        gains: Any = "paper" if variant == "paper" else BLF_MAMBO_GAINS
        return BLF(gains=gains, nominal=nominal)
    if method == "mpc":
        return MPC(nominal=nominal)
    if method == "cbf (backstepping)":
        return CBF(inner=Backstepping(nominal=nominal), nominal=nominal)
    if method == "cbf (pid)":
        return CBF(inner=PID(nominal=nominal), nominal=nominal)
    if method == "backstepping":
        return Backstepping(nominal=nominal)
    if method == "pid":
        return PID(nominal=nominal)
    raise ValueError(method)  # pragma: no cover - METHODS only


def host_controllers() -> list[Any]:
    """The section's controllers that run on the host (MPC, the CBF filters): ``quadblf
    reproduce`` compiles their run kernels (one compile per inner controller) with the
    paper's controllers, before the section's worker processes need them."""
    ctrls = [_controller(m, "mambo", False) for m in METHODS]
    return [c for c in ctrls if c.runs_on == "host"]


def _draw(i: int, duration: float) -> dict[str, Any]:
    """The perturbation of draw ``i``: the same for every method."""
    rng = np.random.default_rng(DRAW_SEED + i)
    return {
        "mass_error": float(rng.uniform(-0.3, 0.3)),
        "wind_speed": float(rng.uniform(0.0, 3.0)),
        "wind_direction": float(rng.uniform(0.0, 2.0 * math.pi)),
        "gust": float(rng.uniform(0.0, 2.0)),
        "wind_seed": int(rng.integers(2**31)),
        "noise_seed": int(rng.integers(2**31)),
        "duration": duration,
    }


def bounds_tasks(
    variants: Sequence[str], draws: int, duration: float
) -> list[tuple[str, str, str, dict[str, Any] | None]]:
    """The runs of the section: ``(variant, case, method, draw)``, the MPC's first (the
    longest, so that two workers finish together); ``draw`` None for a nominal run."""
    tasks: list[tuple[str, str, str, dict[str, Any] | None]] = []
    for v in variants:
        for m in METHODS:
            tasks.append((v, "nominal", m, None))
    if "mambo" in variants:
        for m in METHODS:
            tasks.append(("mambo", TUNED, m, None))
        for i in range(draws):
            d = _draw(i, duration)
            for m in METHODS:
                tasks.append(("mambo", f"draw {i + 1}", m, d))
    return sorted(tasks, key=lambda t: t[2] != "mpc")


def _fly(task: tuple[str, str, str, dict[str, Any] | None], duration: float) -> dict[str, Any]:
    """One run of the section and its row (top-level: worker processes call it)."""
    from ..model.constraints import PAPER_CONSTRAINTS
    from ..model.disturbances import wind_series
    from ..model.dynamics import PlantSettings
    from ..model.parameters import MAMBO
    from ..results.metrics import summary
    from ..sim.settings import SimSettings
    from ..sim.single import simulate

    variant, case, method, draw = task
    plant = PlantSettings(rotor_saturation=variant == "mambo")
    vehicle = MAMBO
    wind = None
    if draw is not None:
        vehicle = MAMBO.with_errors(m=draw["mass_error"])
        plant = replace(plant, drag_area=DRAG_AREA, noise_std=NOISE, noise_seed=draw["noise_seed"])
        wind = wind_series(
            duration,
            mean_speed=draw["wind_speed"],
            direction=draw["wind_direction"],
            turbulence=True,
            gust_amplitude=draw["gust"],
            gust_start=15.0,
            seed=draw["wind_seed"],
        )
    controller = _controller(
        method, variant, designed_on_table_i=draw is not None, tuned=case == TUNED
    )
    result = simulate(
        controller, vehicle=vehicle, plant=plant, settings=SimSettings(duration=duration), wind=wind
    )
    s = summary(result, constraints=PAPER_CONSTRAINTS)
    cv = s["constraint_violations"]
    ratios = {a: float(v["peak_ratio"]) for a, v in cv.items()}
    worst = max(ratios, key=lambda a: ratios[a])
    row: dict[str, Any] = {
        "variant": variant,
        "case": case,
        "method": method,
        "status": s["status"],
        "t_end": float(s["t_end"]),
        "violations": int(sum(int(v["count"]) for v in cv.values())),
        "axes_left": " ".join(a for a, v in cv.items() if int(v["count"]) > 0),
        "margin": ratios[worst],
        "margin_axis": worst,
        **{f"rmse_{a}": float(s["rmse"][a]) for a in ("x", "y", "z")},
        "effort": float(s["control_effort"]),
        "saturation": float(s["saturation_fraction"]),
        # the whole loop's time per plant step (the plant, the law, the host calls)
        "step_us": 1e6
        * result.wall_time
        / max(1, round(result.t_end / result.settings["simulation"]["dt"])),
    }
    compute = s.get("compute")
    if compute is not None:
        row.update(
            period_ms=1e3 * compute["period_s"],
            median_ms=1e3 * compute["median_s"],
            p99_ms=1e3 * compute["p99_s"],
            over_period=compute["over_period"],
            fallbacks=compute["stats"].get("fallbacks", 0.0),
            interventions=compute["stats"].get("interventions", math.nan),
            slack_active=compute["stats"].get("slack_active", math.nan),
        )
    else:  # a compiled law: every step, or simulation.controller_rate
        sim = result.settings["simulation"]
        rate = sim.get("controller_rate")
        row.update(period_ms=1e3 * (1.0 / rate if rate else sim["dt"]))
    if draw is not None:
        row.update({k: v for k, v in draw.items() if k != "duration"})
    if case in ("nominal", TUNED):  # the largest |e|/bound over time, for the figure
        from .._names import AXES
        from ..model.constraints import bound_fraction

        frac = np.max([bound_fraction(result, a, PAPER_CONSTRAINTS) for a in AXES], axis=0)
        keep = slice(None, None, 20)
        row["_series"] = (result.t[keep], frac[keep])
    return row


def _fly_all(tasks: list[Any], duration: float, workers: int) -> list[dict[str, Any]]:
    """The rows of ``tasks``, in their order, flown in ``workers`` spawned processes."""
    from ..interrupts import spawned_map

    if workers <= 1:
        return [_fly(t, duration) for t in tasks]
    return spawned_map(_fly, [(t, duration) for t in tasks], workers)


def run_bounds_study(
    out: Path,
    variants: Sequence[str],
    *,
    draws: int = BOUNDS_DRAWS,
    duration: float = 30.0,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    previous: Path | None = None,
) -> pd.DataFrame:
    """Fly every method of the section into ``out/bounds/<variant>/``; the table's rows.

    Where ``previous`` (the output this study replaces) holds the section flown by the
    same code with the same settings on the same machine, its rows are kept instead, as
    unchanged figures are: every number but the compute times is a deterministic
    function of those, and the compute times are this machine's, measured then (the
    table says when).

    Parameters
    ----------
    out : Path
        The study folder.
    variants : sequence of str
        Of :data:`quadblf.experiments.paper.VARIANTS`.
    draws : int
        Perturbed Mambo scenarios (>= 0), flown by every method with the same draws.
    duration : float
        Simulated time per run (s).
    workers : int, optional
        Worker processes (default: the cores this process may use).
    progress : callable, optional
        Called with a line when done.
    previous : Path, optional
        The output folder this study replaces (``quadblf reproduce``'s ``--out``).

    Returns
    -------
    DataFrame
        :func:`bounds_rows` of ``out``.
    """
    import time

    from .._compile.warmup import _cores
    from ..files import write_json, write_text_atomic

    tic = time.perf_counter()
    tasks = bounds_tasks(variants, draws, duration)
    key = _study_key(variants, draws, duration)
    if previous is not None and _keep(Path(previous), Path(out), key, variants):
        if progress is not None:
            progress(
                f"{TITLE.lower()}: {len(tasks)} runs kept from {previous} (the same code, "
                "settings and machine; their compute times are those measured then)"
            )
        return bounds_rows(out)
    rows = _fly_all(tasks, duration, _cores() if workers is None else workers)
    for v in variants:
        mine = [r for r in rows if r["variant"] == v]
        folder = Path(out) / "bounds" / v
        folder.mkdir(parents=True, exist_ok=True)
        series = {(r["case"], r["method"]): r.pop("_series") for r in mine if "_series" in r}
        df = pd.DataFrame(mine)
        df["order"] = df["method"].map(METHODS.index)
        df = df.sort_values(["case", "order"], key=_case_key).drop(columns="order")
        write_text_atomic(folder / "runs.csv", df.to_csv(index=False))
        margins = {"case": [], "method": [], "t": [], "ratio": []}  # type: dict[str, list[Any]]
        for (c, m), (t, frac) in series.items():
            margins["case"] += [c] * t.size
            margins["method"] += [m] * t.size
            margins["t"] += t.tolist()
            margins["ratio"] += frac.tolist()
        write_text_atomic(folder / "margins.csv", pd.DataFrame(margins).to_csv(index=False))
    write_json(Path(out) / "bounds" / KEY_FILE, {**key, "measured": _now()})
    if progress is not None:
        progress(
            f"{TITLE.lower()}: {len(tasks)} runs ({len(METHODS)} methods, {draws} draws) in "
            f"{time.perf_counter() - tic:.1f} s"
        )
    return bounds_rows(out)


KEY_FILE = "key.json"
"""What the section's runs were flown with (code, settings, machine) and when."""


def _now() -> str:
    import time

    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def _machine() -> str:
    import os
    import platform

    cpu = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores ({platform.node()})"


def _study_key(variants: Sequence[str], draws: int, duration: float) -> dict[str, Any]:
    from .figure_cache import code_fingerprint

    return {
        "code": code_fingerprint(),
        "variants": list(variants),
        "draws": int(draws),
        "duration": float(duration),
        "methods": list(METHODS),
        "tuned": {m: tuned_budget(m) + " " + repr(tuned_gains(m)) for m in METHODS},
        "machine": _machine(),
    }


def _keep(previous: Path, out: Path, key: dict[str, Any], variants: Sequence[str]) -> bool:
    """Copy the section's files from ``previous`` into ``out`` if they were flown with
    ``key``; False (nothing copied) otherwise, or where a file is missing or no regular
    file (a planted link is never followed)."""
    import json

    from ..files import write_bytes_atomic
    from .figure_cache import _regular_bytes

    if any((previous / "bounds" / v).is_symlink() for v in ("", *variants)):
        return False  # a planted link: never followed
    raw = _regular_bytes(previous / "bounds" / KEY_FILE)
    try:
        found = json.loads(raw) if raw is not None else None
    except (ValueError, RecursionError):
        return False
    if not isinstance(found, dict) or {k: found.get(k) for k in key} != key:
        return False
    files = {}
    for v in variants:
        for name in ("runs.csv", "margins.csv"):
            data = _regular_bytes(previous / "bounds" / v / name)
            if data is None:
                return False
            files[Path(v) / name] = data
    for rel, data in files.items():
        (out / "bounds" / rel).parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(out / "bounds" / rel, data)
    write_bytes_atomic(out / "bounds" / KEY_FILE, raw)  # type: ignore[arg-type]
    return True


def measured_when(out: Path) -> str:
    """``"measured 2026-12-25 02:00 UTC on <machine>"`` from the section's key file, or ""."""
    import json

    from .figure_cache import _regular_bytes

    raw = _regular_bytes(Path(out) / "bounds" / KEY_FILE)
    try:
        found = json.loads(raw) if raw is not None else {}
    except (ValueError, RecursionError):
        return ""
    if not isinstance(found, dict) or "measured" not in found:
        return ""
    return f"measured {found['measured']} on {found.get('machine', 'this machine')}"


def _case_key(col: pd.Series) -> pd.Series:
    if col.name == "case":  # nominal first, tuned, then draw 1, 2, ... in number order
        return col.map(lambda c: {"nominal": -2, TUNED: -1}.get(c) or int(str(c).split()[-1]))
    return col


def bounds_rows(out: Path) -> pd.DataFrame:
    """The rows found in ``out/bounds/<variant>/runs.csv``, one table."""
    from .paper import VARIANTS

    frames = [
        pd.read_csv(p)
        for v in VARIANTS
        for p in [Path(out) / "bounds" / v / "runs.csv"]
        if p.is_file()
    ]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


_num = number_cell


NOMINAL_HEADERS = [
    "variant", "method", "status", "violations (axes)", "margin: largest |e|/bound",
    "RMSE x, y, z (m)", "effort", "saturation", "control period (ms)",
    "compute median / p99 (ms)", "calls over the period", "MPC fallbacks / filter actions",
]  # fmt: skip


def _nominal_cells(r: dict[str, Any]) -> list[str]:
    left = f"{int(r['violations'])}" + (f" ({r['axes_left']})" if r["violations"] else "")
    compute = ""
    if _num(r.get("median_ms"), ".3g"):
        compute = f"{_num(r['median_ms'], '.3g')} / {_num(r['p99_ms'], '.3g')}"
    elif _num(r.get("step_us"), ".2g"):  # a compiled law: its loop's mean time per step
        compute = f"{_num(r['step_us'], '.2g')} µs a step (mean, plant included)"
    extra = ""
    if r["method"] == "mpc":
        extra = f"{_num(r.get('fallbacks'), '.0f')} fallbacks"
    elif str(r["method"]).startswith("cbf"):
        extra = (
            f"{_num(r.get('interventions'), '.0f')} interventions, slack at "
            f"{_num(r.get('slack_active'), '.0f')} steps"
        )
    return [
        str(r["variant"]),
        str(r["method"]),
        str(r["status"]),
        left,
        f"{_num(r['margin'], '.3f')} ({r['margin_axis']})",
        ", ".join(_num(r[f"rmse_{a}"], ".3g") for a in ("x", "y", "z")),
        _num(r["effort"], ".3g"),
        _num(r["saturation"], ".3f"),
        _num(r["period_ms"], ".3g"),
        compute,
        _num(r.get("over_period"), ".0f"),
        extra,
    ]


DRAW_HEADERS = [
    "method", "draws", "draws that left a bound", "worst margin", "median RMSE x, y, z (m)",
    "median effort", "compute median / p99 (ms)",
]  # fmt: skip


def _draw_cells(df: pd.DataFrame) -> list[list[str]]:
    rows = []
    for m in METHODS:
        d = df[df["method"] == m]
        if d.empty:
            continue
        compute = ""
        if "median_ms" in d and d["median_ms"].notna().any():
            compute = f"{_num(d['median_ms'].median(), '.3g')} / {_num(d['p99_ms'].max(), '.3g')}"
        rows.append(
            [
                m,
                str(len(d)),
                str(int((d["violations"] > 0).sum())),
                _num(d["margin"].max(), ".3f"),
                ", ".join(_num(d[f"rmse_{a}"].median(), ".3g") for a in ("x", "y", "z")),
                _num(d["effort"].median(), ".3g"),
                compute,
            ]
        )
    return rows


NOTE = (
    "Every method measured against the paper's bounds (section 7.3: |e_phi|, |e_theta| < "
    "pi/10 against each method's desired attitude, |e_psi| < pi, |e_z| < 3 m, |e_x|, |e_y| "
    "< 5 m) on the paper trajectory. margin: the largest |e|/bound of the run (1 or more: a "
    "bound left). The MPC's desired attitude is the reference's flat attitude; a CBF filter's "
    "is that of the controller it filters. Compute: the time of each call of a host "
    "controller (MPC, CBF filter) on this machine, beside its control period; the compiled "
    "controllers run at every 1-ms step. docs/constraints.md gives each formulation."
)


def bounds_section(out: Path, tables: Path) -> tuple[str, str] | None:
    """Write ``tables/bounds.{md,csv}`` and give the report's section: its title and body.

    None where ``out`` holds no results of the section (a study saved by an older
    quadblf).
    """
    from ..files import write_text_atomic

    rows = bounds_rows(out)
    if rows.empty:
        return None
    nominal = rows[rows["case"] == "nominal"]
    tuned = rows[rows["case"] == TUNED]
    draws = rows[~rows["case"].isin(["nominal", TUNED])]
    n_cells = [
        _nominal_cells({str(k): v for k, v in r.items()}) for r in nominal.to_dict("records")
    ]
    t_cells = [_nominal_cells({str(k): v for k, v in r.items()}) for r in tuned.to_dict("records")]
    d_cells = _draw_cells(draws) if not draws.empty else []
    write_text_atomic(tables / "bounds.csv", rows.to_csv(index=False))
    when = measured_when(out)
    note = NOTE + (f" Compute {when}." if when else "")
    md = f"# {TITLE}\n\n{note}\n\n" + markdown_table(NOMINAL_HEADERS, n_cells)
    body = f"<p class='note'>{html.escape(note)}</p>" + html_table(NOMINAL_HEADERS, n_cells)
    svg = margins_figure(out)
    if svg is not None:
        md += f"\n![{MARGINS_TITLE}](../bounds/figures/margins.svg)\n"
        body += (
            f"<figure id='fig-bounds-margins'><img alt='{html.escape(MARGINS_TITLE)}' "
            f"width='900' src='data:image/svg+xml;base64,{base64.b64encode(svg).decode()}'>"
            f"<figcaption>{html.escape(MARGINS_CAPTION)} <span class='file'>"
            "bounds/figures/margins.svg|png</span></figcaption></figure>"
        )
    if d_cells:
        first = draws.iloc[0]
        words = (
            f"The real Mambo with rotor limits under {len(draws) // len(METHODS)} perturbed "
            "scenarios, the same draws for every method: mass error uniform in +-30 % (the "
            "controllers keep Table I's mass), Dryden wind of mean speed up to 3 m/s with a "
            "gust of up to 2 m/s at 15 s (drag C_D A = 0.008 m^2), measurement noise as in "
            f"examples/sweep_robustness.toml (first draw: mass {100 * first['mass_error']:+.1f} %, "
            f"wind {first['wind_speed']:.2f} m/s). Each draw's row is in tables/bounds.csv."
        )
        md += f"\n## Under perturbations\n\n{words}\n\n" + markdown_table(DRAW_HEADERS, d_cells)
        body += f"<p class='note'>{html.escape(words)}</p>" + html_table(DRAW_HEADERS, d_cells)
    if t_cells:
        words = _tuned_words()
        md += f"\n## Tuned with the same budget\n\n{words}\n\n" + markdown_table(
            NOMINAL_HEADERS, t_cells
        )
        body += f"<p class='note'>{html.escape(words)}</p>" + html_table(NOMINAL_HEADERS, t_cells)
    write_text_atomic(tables / "bounds.md", md)
    return TITLE, body


MARGINS_TITLE = "Largest |e|/bound over time, each method's nominal run"
MARGINS_ZOOM = (2.5, 4.5)
"""The zoomed time window (s): the paper reference's step at t = 3 s."""
MARGINS_CAPTION = (
    "At each time (every 20 ms), the largest of the six |e|/bound ratios of each method's "
    "nominal run (the paper's bounds): a line at or above 1 has left a bound. Solid: the "
    "default presets; on the Mambo, dotted: the gains tuned with the same budget."
)


def margins_figure(out: Path) -> bytes | None:
    """Draw ``out/bounds/figures/margins.{svg,png}`` from the section's ``margins.csv``
    files (kept as they are where those and the code are unchanged, as the report's
    figures are) and return the SVG's bytes; None without any ``margins.csv``."""
    from ..files import ensure_dir, write_figure
    from . import figure_cache as fc
    from .paper import VARIANTS

    found = {}
    for v in VARIANTS:
        data = fc._regular_bytes(Path(out) / "bounds" / v / "margins.csv")
        if data is not None:
            found[v] = data
    if not found:
        return None
    folder = ensure_dir(Path(out) / "bounds" / "figures", root=out)
    svg, png = folder / "margins.svg", folder / "margins.png"
    value = fc.digest(fc.code_fingerprint(), ["bounds margins", found], [], [])
    kept = fc.kept(svg, value, [svg, png])
    if kept is not None:
        return kept[1][svg]
    fig = _margins_plot(found)
    data = write_figure(fig, svg)
    write_figure(fig, png, dpi=110)
    fc.write_sidecar(svg, value, [svg, png], {"title": MARGINS_TITLE})
    return data


def _margins_plot(found: dict[str, bytes]) -> Any:
    """The margins figure of the ``margins.csv`` bytes of each variant (a Matplotlib
    ``Figure``, no pyplot): a row per variant, the whole run and the step zoomed."""
    import io

    from matplotlib.figure import Figure

    from ..control import registry

    fig = Figure(figsize=(11.0, 3.4 * len(found)), layout="constrained")
    grid = fig.subplots(len(found), 2, squeeze=False, width_ratios=[2.2, 1.0])
    for (ax, zoom), (v, data) in zip(grid, found.items(), strict=True):
        df = pd.read_csv(io.BytesIO(data))
        cases = df["case"] if "case" in df else pd.Series("nominal", index=df.index)
        for (case, method), d in df.groupby([cases, df["method"]], sort=False):
            name = "cbf" if str(method).startswith("cbf") else str(method)
            style = ":" if case == TUNED else ("--" if method == "cbf (pid)" else "-")
            label = f"{method}" + (" (tuned)" if case == TUNED else "")
            for a in (ax, zoom):
                a.plot(d["t"], d["ratio"], style, lw=1.1, color=registry.colour(name), label=label)
        for a in (ax, zoom):
            a.axhline(1.0, color="k", lw=0.8)
        ax.set_ylabel("largest |e| / bound")
        ax.set_title(f"{v} variant")
        zoom.set_xlim(*MARGINS_ZOOM)
        zoom.set_title(f"{v}: around the reference's step")
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    for a in grid[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle(MARGINS_TITLE)
    fig.suptitle(MARGINS_TITLE)
    return fig


def _tuned_words() -> str:
    budgets = sorted({tuned_budget(m) for m in METHODS})
    return (
        "Every method with its gains tuned by quadblf tune with the same budget ("
        + "; ".join(budgets)
        + f", {TUNED_FILE} and examples/tune_bounds_cbf_pid.toml): CMA-ES from each "
        "method's default preset, 2 draws of the perturbed Mambo per candidate (mass +-30 %, "
        "wind up to 3 m/s with a gust, noise), a candidate whose run leaves a bound ranked "
        "below every one without. Flown here on the real Mambo with rotor limits, nominal. "
        "The budget is the MPC's: the compiled controllers' shipped 'tuned' presets had 300 "
        "evaluations of 18 runs each, about 19 CPU-hours for the MPC on this machine."
    )
