"""Sweeps and plant/nominal models checked against independent computations (issue 18, item 2)."""

from __future__ import annotations

import numpy as np
import pytest

from quadblf import MAMBO, Backstepping, PlantSettings, SimSettings, simulate
from quadblf.model.disturbances import wind_series
from quadblf.references import Hover
from quadblf.sweep import draw_run, parse_sweep
from quadblf.sweep.run import simulate_chunk

SWEEP = {
    "sweep": {"name": "rows", "runs": 3, "seed": 11},
    "controllers": [{"type": "backstepping"}],
    "scenario": {"duration": 2.0, "rotor_saturation": True},
    "uncertainty": {
        "m": {"dist": "uniform", "low": -0.3, "high": 0.3},
        "Ix": {"dist": "uniform", "low": -0.2, "high": 0.2},
    },
    "initial_state": {"z": {"dist": "normal", "mean": 0.0, "std": 0.05}},
    "wind": {
        "mean_speed": {"dist": "uniform", "low": 0.5, "high": 3.0},
        "direction": {"dist": "uniform", "low": 0.0, "high": 6.283185307179586},
        "turbulence": True,
        "gust_amplitude": {"dist": "uniform", "low": 0.0, "high": 1.0},
        "gust_start": 0.5,
        "gust_duration": 0.5,
    },
    "noise": {"phi": 0.002, "z": 0.005},
}


def _single(spec, draw, *, nominal_errors: bool):
    """simulate() of one sweep run, built here from the drawn values."""
    vehicle = MAMBO.with_errors(m=draw["unc_m"], Ix=draw["unc_Ix"])
    controller = Backstepping(nominal=vehicle if nominal_errors else MAMBO)
    plant = PlantSettings(
        rotor_saturation=True,
        drag_area=spec.wind.drag_area,
        noise_std={"phi": 0.002, "z": 0.005},
        noise_seed=int(draw["noise_seed"]) % 2**52,
    )
    wind = wind_series(
        2.0,
        mean_speed=draw["wind_speed"],
        direction=draw["wind_direction"],
        turbulence=True,
        gust_amplitude=draw["gust_amplitude"],
        gust_start=0.5,
        gust_duration=0.5,
        seed=int(draw["wind_seed"]),
    )
    x0 = np.zeros(12)
    x0[6] = draw["x0_z"]
    return simulate(
        controller,
        spec.reference,
        vehicle=vehicle,
        plant=plant,
        settings=SimSettings(duration=2.0),
        x0=x0,
        wind=wind,
    )


def test_sweep_row_equals_simulate_of_its_drawn_plant_and_nominal_model() -> None:
    """Each row is simulate() with the drawn plant and the Table I nominal model;
    the same run with the drawn errors given to the nominal model too differs,
    so the uncertainty reaches the plant and not the controller's model."""
    spec = parse_sweep(SWEEP)
    assert spec.wind_enabled and spec.wind.drag_area > 0.0
    table = simulate_chunk(SWEEP, 3, 11, [0, 1, 2])
    for i in range(3):
        draw = draw_run(spec, i)
        row = table[table["run"] == i].iloc[0]
        for k, v in draw.items():
            assert row[k] == v, k
        r = _single(spec, draw, nominal_errors=False)
        assert row["status"] == r.status.value
        m = r.metrics()
        for a in ("x", "y", "z", "phi", "theta", "psi"):
            assert row[f"rmse_{a}"] == pytest.approx(m["rmse"][a], rel=1e-12, abs=1e-15), a
        for k in ("u1_peak", "u1_final", "u1_steady", "control_effort"):
            assert row[k] == pytest.approx(m[k], rel=1e-12), k
        wrong = _single(spec, draw, nominal_errors=True).metrics()
        assert abs(wrong["rmse"]["z"] - row["rmse_z"]) > 1e-6 * row["rmse_z"]


@pytest.mark.parametrize(
    ("plant_err", "nominal_err"), [(0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2)]
)
def test_mass_error_gives_the_steady_z_offset_backstepping_predicts(plant_err, nominal_err) -> None:
    """With plant mass m and nominal mass m_hat, section 4.2's U1 = m_hat/(c c)(g - v_z)
    holds hover only if v_z = g (1 - m/m_hat); at rest v_z = e7 (1 + k7 k8), so
    e7 = z_d - z = g (1 - m/m_hat) / (1 + k7 k8) and the steady U1 is the *plant's*
    weight m g. The sign tells plant from nominal: a heavy plant sags (z grows, down)."""
    m = MAMBO.m * (1 + plant_err)
    m_hat = MAMBO.m * (1 + nominal_err)
    k7, k8 = 2.7, 1.4
    r = simulate(
        Backstepping(nominal=MAMBO.with_errors(m=nominal_err)),
        Hover(),
        vehicle=MAMBO.with_errors(m=plant_err),
        settings=SimSettings(duration=15.0),
    )
    assert r.success
    e7 = r.ref("z_d")[-1] - r.state("z")[-1]
    predicted = MAMBO.g * (1.0 - m / m_hat) / (1.0 + k7 * k8)
    assert abs(predicted) > 0.3
    assert e7 == pytest.approx(predicted, rel=1e-3)
    assert r.u[-1, 0] == pytest.approx(m * MAMBO.g, rel=1e-4)


@pytest.fixture(scope="module")
def short_run():
    from quadblf import PaperTrajectory

    return simulate(Backstepping(), PaperTrajectory(), settings=SimSettings(duration=4.0))


def test_rmse_and_max_error_against_numpy_written_here(short_run) -> None:
    from quadblf.results.metrics import max_abs_error, rmse

    r = short_run
    desired = {
        "x": r.ref("x_d"),
        "y": r.ref("y_d"),
        "z": r.ref("z_d"),
        "phi": r.diagnostics["phi_d"],
        "theta": r.diagnostics["theta_d"],
        "psi": r.ref("psi_d"),
    }
    col = {"x": 8, "y": 10, "z": 6, "phi": 0, "theta": 2, "psi": 4}
    for window in (None, (2.5, 3.5)):
        sel = np.ones(r.t.size, bool) if window is None else (r.t >= 2.5) & (r.t <= 3.5)
        got = rmse(r, window=window)
        peak = max_abs_error(r, window=window)
        for a in desired:
            e = (desired[a] - r.x[:, col[a]])[sel]
            if a in ("phi", "theta", "psi"):
                e = e * 180.0 / np.pi
            assert e.size == (r.t.size if window is None else 1001)
            assert got[a] == pytest.approx(np.sqrt(np.sum(e**2) / e.size), rel=1e-12, abs=1e-300)
            assert peak[a] == pytest.approx(np.max(np.abs(e)), rel=1e-12, abs=1e-300)
        assert got["x"] > 0.0 and got["phi"] > 0.0


def test_violation_counting_on_hand_made_excursions(short_run) -> None:
    """Errors actual - desired set by hand: two excursions beyond +5 m / -5 m on x."""
    import dataclasses

    from quadblf.model.constraints import Constraints, constraint_violations

    r = short_run
    x = r.x.copy()
    e = np.zeros(r.t.size)
    e[500:700] = 6.0  # 200 samples above the upper bound
    e[1000:1100] = -7.5  # 100 samples below the lower bound
    e[1500] = 5.0  # exactly on the barrier counts as outside
    x[:, 8] = r.ref("x_d") + e
    v = constraint_violations(dataclasses.replace(r, x=x), Constraints(x=5.0))["x"]
    assert v["count"] == 3
    assert v["time_outside"] == pytest.approx(301 * 1e-3, rel=1e-9)
    assert v["first_time"] == pytest.approx(0.5, abs=1e-12)
    assert v["peak_ratio"] == pytest.approx(1.5, rel=1e-12)
