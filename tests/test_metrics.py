import math

import numpy as np
import pytest

from quadblf._names import REF_NAMES, STATE_NAMES
from quadblf.errors import ConfigError
from quadblf.results import metrics as M
from quadblf.results.result import SimResult
from quadblf.results.status import Status


def synthetic(n=1001, dt=0.01):
    t = np.arange(n) * dt
    x = np.zeros((n, 12))
    ref = np.zeros((n, 18))
    # x error: 0.2 m until t = 4, then 0.01 m; z error alternating +-0.1 m
    x[:, STATE_NAMES.index("x")] = np.where(t < 4.0, -0.2, -0.01)
    x[:, STATE_NAMES.index("z")] = 0.1 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    x[:, STATE_NAMES.index("phi")] = math.radians(2.0)
    u = np.zeros((n, 4))
    u[:, 0] = np.linspace(0.3, 0.9, n)
    u[:, 1] = 1e-3
    oor = np.zeros((n, 4), dtype=bool)
    oor[:100, 2] = True
    diag = {
        "phi_d": np.zeros(n),
        "theta_d": np.zeros(n),
        "thrust_guard": np.zeros(n),
        "tilt_limited": np.zeros(n),
    }
    diag["tilt_limited"][:50] = 1.0
    return SimResult(
        t=t,
        x=x,
        reference=ref,
        u=u,
        u_applied=u,
        rotor_speeds=np.zeros((n, 4)),
        rotor_out_of_range=oor,
        diagnostics=diag,
        controller_states=np.zeros((n, 0)),
        controller_state_names=(),
        status=Status.COMPLETED,
        message="",
        t_end=float(t[-1]),
    )


def test_rmse_units_and_values():
    r = synthetic()
    e = M.rmse(r)
    n_before = np.sum(r.t < 4.0)
    assert e["x"] == pytest.approx(
        math.sqrt((n_before * 0.04 + (r.t.size - n_before) * 1e-4) / r.t.size)
    )
    assert e["z"] == pytest.approx(0.1)
    assert e["phi"] == pytest.approx(2.0)  # degrees
    assert e["theta"] == 0.0 and e["y"] == 0.0
    assert M.rmse(r, window=(5.0, 10.0))["x"] == pytest.approx(0.01)
    assert M.max_abs_error(r)["x"] == pytest.approx(0.2)
    assert "x_d" in REF_NAMES


def test_thrust_metrics_and_effort():
    r = synthetic()
    assert M.thrust_peak(r) == pytest.approx(0.9)
    assert M.thrust_final(r) == pytest.approx(0.9)
    assert M.thrust_steady(r, last=1.0) == pytest.approx(np.mean(r.u[r.t >= 9.0, 0]))
    expected = np.sum((r.u[:-1, 0] ** 2 + 1e-6) * 0.01)
    assert M.control_effort(r) == pytest.approx(expected)


def test_saturation_and_guards():
    r = synthetic()
    assert M.saturation_fraction(r) == pytest.approx(100 / 1001)
    assert M.guard_fractions(r)["tilt_limited"] == pytest.approx(50 / 1001)


def test_convergence_time():
    r = synthetic()
    # z alternates +-0.1 forever: never below 0.05 in norm
    assert M.convergence_time(r, tol=0.05) is None
    assert M.convergence_time(r, tol=0.15, axes=("x", "z")) == pytest.approx(4.0)
    assert M.convergence_time(r, tol=0.05, axes=("x",)) == pytest.approx(4.0)
    assert M.convergence_time(r, tol=0.5, axes=("x",)) == 0.0
    with pytest.raises(ConfigError):
        M.convergence_time(r, tol=0.0)


def test_bad_window():
    r = synthetic()
    with pytest.raises(ConfigError, match="window"):
        M.rmse(r, window=(5.0, 1.0))
    with pytest.raises(ConfigError, match="window"):
        M.rmse(r, window=(50.0, 60.0))


def test_summary_is_json_ready():
    import json

    from quadblf.files import to_jsonable

    s = M.summary(synthetic())
    text = json.dumps(to_jsonable(s), allow_nan=False)
    assert '"status": "completed"' in text
    assert set(s["rmse"]) == {"x", "y", "z", "phi", "theta", "psi"}
