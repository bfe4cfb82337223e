"""Batch simulation: a batch equals its single runs, its metrics equal summary(), and it
does not depend on threads or chunking; bad inputs are refused with the field named.

The runs are 4 s of the paper scenario (the t = 3 s reference jump included) so that
each batch takes well under a second once compiled.
"""

import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from quadblf import (
    BLF,
    MAMBO,
    Adaptive,
    Backstepping,
    BacksteppingGains,
    Circle,
    Constraints,
    Hover,
    PlantSettings,
    SimSettings,
    Status,
    simulate,
)
from quadblf import _layout as L
from quadblf.control import MAMBO_LIMITS_GAINS
from quadblf.errors import ConfigError
from quadblf.results import table as MT
from quadblf.results.metrics import summary
from quadblf.sim.batch import BatchInputs, Run, pack_runs, simulate_arrays, simulate_batch

from .golden.measured import load as load_measured

SHORT = SimSettings(duration=4.0)
# measured anchors with their provenance: tests/golden/measured.py
MEASURED = load_measured()

SERIES = ("t", "x", "reference", "u", "u_applied", "rotor_speeds", "rotor_out_of_range")


def _assert_close(a, b, path="", rtol=1e-9):
    """Recursive comparison of metric dictionaries: floats to rtol, the rest exactly."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for k in a:
            _assert_close(a[k], b[k], f"{path}.{k}", rtol)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{path}[{i}]", rtol)
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b is not None, path
        assert a == pytest.approx(b, rel=rtol, abs=1e-300, nan_ok=True), path
    else:
        assert a == b, (path, a, b)


def _same_result(single, rb):
    for name in SERIES:
        assert np.array_equal(getattr(single, name), getattr(rb, name)), name
    assert np.array_equal(single.controller_states, rb.controller_states)
    assert single.diagnostics.keys() == rb.diagnostics.keys()
    for k, v in single.diagnostics.items():
        assert np.array_equal(v, rb.diagnostics[k]), k
    assert single.status is rb.status and single.message == rb.message
    _assert_close(single.event, rb.event, rtol=0.0)
    assert single.t_end == rb.t_end
    assert single.projection_clips == rb.projection_clips


# every controller, saturation, rigid body, motor lag, an early end of each kind
RUNS = [
    Run(Backstepping()),
    Run(Adaptive(gains=MAMBO_LIMITS_GAINS)),
    Run(Adaptive(gains="paper")),
    Run(BLF(gains="paper")),
    Run(Backstepping(), plant=PlantSettings(rotor_saturation=True)),
    Run(
        Adaptive(gains="paper"), plant=PlantSettings(rotor_saturation=True)
    ),  # tilt limit at 3.47 s
    Run(BLF(gains="paper"), plant=PlantSettings(rotor_saturation=True)),  # barrier left at 3.2 s
    Run(BLF(gains="paper"), plant=PlantSettings(model="rigid_body")),
    Run(Backstepping(), plant=PlantSettings(motor_time_constant=0.01)),
    Run(
        Adaptive(gains=MAMBO_LIMITS_GAINS, nominal=MAMBO.with_errors(m=0.3, Iz=0.2)),
        reference=Circle(),
        vehicle=MAMBO.with_errors(Ix=-0.1),
        x0=[0.05, 0, -0.03, 0, 0.1, 0, 0.2, 0, 0.1, 0, -0.1, 0],
    ),
    Run(
        BLF(gains="paper", constraints=Constraints(x=(-0.05, 0.2), y=0.3))
    ),  # asymmetric bounds, barrier
]


@pytest.fixture(scope="module")
def batch():
    return simulate_batch(RUNS, settings=SHORT, record="all")


def test_batch_equals_single_runs_run_by_run(batch):
    assert len(batch) == len(RUNS)
    statuses = set()
    for i, run in enumerate(RUNS):
        single = simulate(
            run.controller, run.reference, vehicle=run.vehicle, plant=run.plant,
            settings=SHORT, x0=np.array(run.x0),
        )  # fmt: skip
        _same_result(single, batch.result(i))
        assert batch.status[i] == single.status.value
        statuses.add(single.status)
    assert statuses == {Status.COMPLETED, Status.TILT_LIMIT, Status.BARRIER_LEFT}


def test_online_metrics_equal_summary(batch):
    for i in range(len(RUNS)):
        expected = summary(batch.result(i))
        _assert_close(expected, batch.metrics(i), f"run {i}")
    # the BLF runs carry Proposition 1
    assert "prop1_bound" in batch.metrics(3) and "prop1_bound" not in batch.metrics(0)


def test_metric_arrays_and_dataframe(batch):
    df = batch.to_dataframe()
    assert len(df) == len(RUNS)
    assert {"status", "rmse_x", "max_abs_error_phi", "convergence_time", "violations_y"} <= set(
        df.columns
    )
    assert batch.rmse.shape == (len(RUNS), 6) and np.all(batch.rmse >= 0.0)
    # the run that left its barrier reports it as event, the completed ones do not
    assert batch.event_quantity[6] == "theta" and batch.event_quantity[0] == ""
    assert np.isnan(batch.event_time[0]) and batch.event_time[6] == pytest.approx(
        MEASURED["batch_blf_saturated_barrier_time"]
    )
    assert np.array_equal(batch.success, batch.status == "completed")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_non_finite_run_metrics():
    settings = SimSettings(duration=2.0, dt=0.01)
    gains = BacksteppingGains(k5=1e5, k6=1e5)
    run = Run(Backstepping(gains=gains), reference=Hover(yaw=0.5), x0="origin")  # a yaw error
    out = simulate_batch([run], settings=settings, record=[0])
    single = simulate(run.controller, run.reference, settings=settings, x0=run.x0)
    assert single.status is Status.NONFINITE
    _same_result(single, out.result(0))
    _assert_close(summary(single), out.metrics(0))


def test_metrics_use_every_step_and_record_every_decimates():
    runs = [Run(Backstepping()), Run(BLF(gains="paper"))]
    out = simulate_batch(runs, settings=SHORT, record=[1], record_every=10)
    single = simulate(BLF(gains="paper"), settings=SimSettings(duration=4.0, record_every=10))
    _same_result(single, out.result(1))
    every = simulate(BLF(gains="paper"), settings=SHORT)
    _assert_close(summary(every), out.metrics(1))
    assert list(out.results) == [1]
    with pytest.raises(ConfigError, match="record"):
        out.result(0)


def _varied_runs(n, seed):
    rng = np.random.default_rng(seed)
    kinds = (Backstepping, lambda: Adaptive(gains=MAMBO_LIMITS_GAINS), BLF)
    runs = []
    for i in range(n):
        err = {
            k: float(v) for k, v in zip(("m", "Ix", "Iy"), rng.uniform(-0.2, 0.2, 3), strict=True)
        }
        x0 = np.zeros(12)
        x0[[4, 6]] = rng.uniform(-0.1, 0.1, 2)  # yaw and height: inside every barrier
        runs.append(Run(kinds[i % 3](), vehicle=MAMBO.with_errors(**err), x0=x0))
    return runs


def test_results_independent_of_threads_and_chunking():
    runs = _varied_runs(24, seed=7)
    settings = SimSettings(duration=3.5)
    inputs = pack_runs(runs)
    ref = simulate_arrays(inputs, settings=settings, threads=1, chunk_size=24)
    for threads in range(1, numba.config.NUMBA_NUM_THREADS + 1):
        for chunk in (1, 5, None):
            out = simulate_arrays(inputs, settings=settings, threads=threads, chunk_size=chunk)
            assert np.array_equal(out.values, ref.values, equal_nan=True), (threads, chunk)
    # and the runs differ from one another, so the comparison means something
    assert np.unique(ref.rmse[:, 4]).size == len(runs)


def test_array_entry_point_and_sweep_columns():
    """Sweeps change columns of packed inputs; the array path then equals single runs."""
    inputs = pack_runs([Run(Backstepping())] * 3)
    masses = [0.05, 0.063, 0.08]
    inputs.P[:, L.P_M] = masses  # the plant's mass; the controller keeps its nominal model
    out = simulate_arrays(inputs, settings=SHORT)
    for i, m in enumerate(masses):
        single = simulate(Backstepping(nominal=MAMBO), vehicle=replace(MAMBO, m=m), settings=SHORT)
        _assert_close(summary(single), out.metrics(i), f"m = {m}")
    assert out.u1_final[0] < out.u1_final[1] < out.u1_final[2]  # heavier, more thrust


def test_raw_arrays_default_bounds_and_unpadded_y0():
    packed = pack_runs([Run(Backstepping())] * 2)
    raw = BatchInputs(P=packed.P, C=packed.C, R=packed.R, y0=packed.y0[:, : L.NXP + 4])
    out = simulate_arrays(raw, settings=SHORT)
    ref = simulate_arrays(packed, settings=SHORT)
    assert np.array_equal(out.values, ref.values, equal_nan=True)


def _inputs(n=3):
    return pack_runs([Run(Backstepping())] * n)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda b: setattr(b, "C", b.C[:2]), "C"),  # mismatched number of runs
        (lambda b: setattr(b, "R", b.R[:, :5]), "R"),  # wrong width
        (lambda b: setattr(b, "y0", b.y0[:, :10]), "y0"),
        (lambda b: setattr(b, "bounds", b.bounds[:2]), "bounds"),
        (lambda b: b.P.__setitem__((1, L.P_M), math.nan), "P[1, m]"),
        (lambda b: b.C.__setitem__((2, L.C_K + 3), math.inf), "C[2, k4]"),
        (lambda b: b.P.__setitem__((0, L.P_IX), -1.0), "P[0, Ix]"),
        (lambda b: b.C.__setitem__((1, L.C_KIND), 7.0), "C[1, kind]"),
        (lambda b: b.C.__setitem__((1, L.C_NXC), 9.0), "C[1, n_states]"),
        (lambda b: b.R.__setitem__((0, L.R_KIND), 99.0), "R[0, kind]"),
        (lambda b: b.bounds.__setitem__((2, 4, 0), 0.5), "bounds[2, x]"),
        (lambda b: b.y0.__setitem__((1, 2), 1.5), "y0[1, theta]"),
        (lambda b: b.P.__setitem__((2, L.P_MODEL), 0.5), "P[2, model]"),
        (lambda b: b.P.__setitem__((1, L.P_GYRO), -1.0), "P[1, gyroscopic_sign]"),
        (lambda b: b.C.__setitem__((0, L.C_MAXTILT), 2.0), "C[0, max_tilt]"),
    ],
)
def test_bad_array_inputs_name_the_field(mutate, field):
    inputs = _inputs()
    mutate(inputs)
    with pytest.raises(ConfigError) as info:
        simulate_arrays(inputs, settings=SHORT)
    assert info.value.field == field


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"threads": 0}, "threads"),
        ({"threads": 1000}, "threads"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"record": [5]}, "record"),
        ({"record": "some"}, "record"),
        ({"record_every": 0}, "record_every"),
        ({"tol": -1.0}, "tol"),
        ({"record": "all", "max_record_bytes": 1e3}, "record"),
    ],
)
def test_bad_batch_settings(kwargs, field):
    with pytest.raises(ConfigError) as info:
        simulate_batch([Run(Backstepping())] * 3, settings=SHORT, **kwargs)
    assert info.value.field == field


def test_bad_runs():
    with pytest.raises(ConfigError, match="runs"):
        simulate_batch([])
    with pytest.raises(ConfigError, match=r"runs\[1\]"):
        simulate_batch([Run(Backstepping()), Backstepping()])  # type: ignore[list-item]
    with pytest.raises(ConfigError, match="x0"):
        Run(Backstepping(), x0=np.zeros(11))
    with pytest.raises(ConfigError, match="x0"):
        Run(Backstepping(), x0=[math.nan] + [0.0] * 11)
    with pytest.raises(ConfigError, match="controller"):
        Run("backstepping")  # type: ignore[arg-type]
    # a BLF start outside its barrier names the run and the axis
    x0 = np.zeros(12)
    x0[6] = 5.0  # z error 4 m > eps = 3 m
    with pytest.raises(ConfigError) as info:
        simulate_batch(
            [Run(BLF(gains="paper")), Run(BLF(gains="paper"), reference=Hover(), x0=x0)],
            settings=SHORT,
        )
    assert info.value.field == "runs[1].x0.z"
    with pytest.raises(ConfigError, match="inputs"):
        simulate_arrays("P, C, R")  # type: ignore[arg-type]


def test_metrics_only_batch_keeps_no_time_series():
    out = simulate_batch([Run(Backstepping())] * 4, settings=SHORT)
    assert out.results == {} and out.values.shape == (4, MT.NM)
    assert out.values.nbytes == 4 * MT.NM * 8
    assert isinstance(out.runs, list) and isinstance(pack_runs(out.runs), BatchInputs)
