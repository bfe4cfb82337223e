"""Table references (quadblf.references.Tabulated): samples joined by polynomials.

Each check compares the compiled kernel with a computation written here or by
SciPy's own evaluation of the same interpolant: closed-form trajectories, a
polynomial the Hermite pieces must reproduce exactly, and SciPy's ``BPoly`` /
``BSpline`` objects evaluated by SciPy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.interpolate import BPoly, make_interp_spline

from quadblf import SimSettings, simulate
from quadblf import _layout as L
from quadblf.cli import main
from quadblf.control import registry
from quadblf.errors import ConfigError
from quadblf.model.constraints import AXES
from quadblf.references import Circle, Tabulated, reference_from_dict
from quadblf.sim.batch import BatchInputs, Run, pack_runs, simulate_arrays, simulate_batch

RNG = np.random.default_rng(20261216)


def _circle(t, r=0.6, w=0.9, c=(0.2, -0.1, 1.0), phase=0.4):
    """x = cx + r cos(w t + phase), y = cy + r sin(w t + phase), z constant, and
    the first four derivatives, written out by hand: (5, n, 3)."""
    a = w * np.asarray(t) + phase
    out = np.zeros((5, len(a), 3))
    for m in range(5):
        # d^m/dt^m cos = w^m cos(a + m pi/2), sin likewise
        out[m, :, 0] = r * w**m * np.cos(a + m * np.pi / 2) + (c[0] if m == 0 else 0.0)
        out[m, :, 1] = r * w**m * np.sin(a + m * np.pi / 2) + (c[1] if m == 0 else 0.0)
        out[m, :, 2] = c[2] if m == 0 else 0.0
    return out


def test_hermite_table_follows_a_circle_between_its_samples():
    t = np.linspace(0.0, 20.0, 401)  # every 50 ms
    d = _circle(t)
    ref = Tabulated.from_samples(t, d[0], velocity=d[1], acceleration=d[2], jerk=d[3], snap=d[4])
    tq = np.sort(RNG.uniform(0.0, 20.0, 400))
    got = ref.evaluate(tq)
    want = _circle(tq)
    # degree-9 Hermite pieces: the m-th derivative's error scales as (w h)^(10 - m);
    # with w h = 0.045 these bounds hold with a margin of about 10
    for m, (key, atol) in enumerate(
        (("position", 1e-12), ("velocity", 1e-10), ("acceleration", 1e-8), ("jerk", 1e-6),
         ("snap", 1e-4))
    ):  # fmt: skip
        np.testing.assert_allclose(getattr(got, key), want[m], rtol=0, atol=atol, err_msg=key)
    np.testing.assert_array_equal(got.yaw, 0.0)


def test_hermite_pieces_reproduce_a_polynomial_of_degree_nine_exactly():
    """Matching five derivatives at both ends determines a degree-9 polynomial: the
    table of such a polynomial is that polynomial (to rounding), and so is yaw's
    quintic from three."""
    p = np.polynomial.Polynomial(RNG.normal(size=10) / np.arange(1, 11) ** 2)
    q = np.polynomial.Polynomial(RNG.normal(size=6))
    t = np.array([0.0, 0.3, 1.1, 1.5, 2.0])  # uneven spacing on purpose
    pos = np.stack([p(t), -p(t), 0.5 * p(t) + 1.0], axis=1)
    ders = [
        np.stack([p.deriv(m)(t), -p.deriv(m)(t), 0.5 * p.deriv(m)(t)], axis=1) for m in (1, 2, 3, 4)
    ]
    ref = Tabulated.from_samples(
        t, pos, velocity=ders[0], acceleration=ders[1], jerk=ders[2], snap=ders[3],
        yaw=q(t), yaw_rate=q.deriv(1)(t), yaw_acceleration=q.deriv(2)(t),
    )  # fmt: skip
    tq = np.linspace(0.0, 2.0, 97)[:-1]
    got = ref.evaluate(tq)
    for m, key in enumerate(("position", "velocity", "acceleration", "jerk", "snap")):
        scale = np.max(np.abs(p.deriv(m)(tq))) if m else np.max(np.abs(p(tq)))
        np.testing.assert_allclose(getattr(got, key)[:, 0], p.deriv(m)(tq), atol=1e-11 * scale)
        np.testing.assert_allclose(getattr(got, key)[:, 1], -p.deriv(m)(tq), atol=1e-11 * scale)
    np.testing.assert_allclose(got.yaw, q(tq), atol=1e-12)
    np.testing.assert_allclose(got.yaw_rate, q.deriv(1)(tq), atol=1e-11)
    np.testing.assert_allclose(got.yaw_acceleration, q.deriv(2)(tq), atol=1e-10)


def test_the_compiled_table_equals_scipys_own_interpolants():
    """The kernel's evaluation of the converted coefficients against SciPy evaluating
    the interpolant it built: the spline (positions only) and the Hermite form."""
    t = np.cumsum(RNG.uniform(0.05, 0.2, 40))
    pos = np.cumsum(RNG.normal(scale=0.05, size=(40, 3)), axis=0)
    vel = RNG.normal(size=(40, 3))
    yaw = np.cumsum(RNG.normal(scale=0.1, size=40))
    spline = Tabulated.from_samples(t, pos, yaw=yaw)
    hermite = Tabulated.from_samples(t, pos, velocity=vel)
    tq = np.sort(RNG.uniform(t[0], t[-1], 300))
    s_got, h_got = spline.evaluate(tq), hermite.evaluate(tq)
    keys = ("position", "velocity", "acceleration", "jerk", "snap")
    for a in range(3):
        bs = make_interp_spline(t, pos[:, a], k=5)
        bp = BPoly.from_derivatives(t, np.stack([pos[:, a], vel[:, a]], axis=1))
        for m, key in enumerate(keys):
            want_s, want_h = bs(tq, nu=m), bp(tq, nu=m)
            np.testing.assert_allclose(
                getattr(s_got, key)[:, a], want_s, rtol=1e-9, atol=1e-9 * np.max(np.abs(want_s))
            )
            np.testing.assert_allclose(
                getattr(h_got, key)[:, a], want_h, rtol=1e-9, atol=1e-9 * np.max(np.abs(want_h))
            )
    # at a break the piece that starts there is in force (as for the paper's jump, and
    # as SciPy evaluates): the velocity-only pieces' acceleration jumps at the breaks
    at = hermite.evaluate(t[1:-1]).acceleration
    for a in range(3):
        bp = BPoly.from_derivatives(t, np.stack([pos[:, a], vel[:, a]], axis=1))
        np.testing.assert_allclose(at[:, a], bp(t[1:-1], nu=2), rtol=1e-9, atol=1e-9)
        assert np.max(np.abs(bp(t[1:-1], nu=2) - bp(t[1:-1] - 1e-9, nu=2))) > 1.0  # it jumps
    by = make_interp_spline(t, yaw, k=5)
    np.testing.assert_allclose(s_got.yaw, by(tq), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s_got.yaw_rate, by(tq, nu=1), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(s_got.yaw_acceleration, by(tq, nu=2), rtol=1e-9, atol=1e-9)


def test_outside_its_samples_the_table_holds_the_end_points():
    t = np.linspace(1.0, 3.0, 9)
    d = _circle(t)
    ref = Tabulated.from_samples(t, d[0], velocity=d[1])
    before, after = ref.evaluate([0.0, 0.5]), ref.evaluate([3.0, 10.0])
    np.testing.assert_allclose(before.position, d[0][[0, 0]], atol=1e-15)
    np.testing.assert_allclose(after.position, d[0][[-1, -1]], atol=1e-13)
    for s in (before, after):
        for key in ("velocity", "acceleration", "jerk", "snap"):
            np.testing.assert_array_equal(getattr(s, key), 0.0)
    assert ref.discontinuities == (3.0,)  # it was moving at its end
    assert ref.t_end == 3.0 and np.array_equal(ref.breaks, t)


def test_a_run_on_a_table_of_the_circle_is_the_run_on_the_circle():
    """The closed-loop run on the sampled circle (every 0.1 s) against the run on
    quadblf's closed-form circle, and a batch of both against the single runs."""
    c = Circle(center=(0.0, 0.0, 1.0), radius=0.5, omega=0.5)
    t = np.linspace(0.0, 10.5, 106)
    s = c.evaluate(t)
    tab = Tabulated.from_samples(
        t, s.position, velocity=s.velocity, acceleration=s.acceleration, jerk=s.jerk, snap=s.snap
    )
    settings = SimSettings(duration=10.0)
    a = simulate(registry.make("blf"), c, x0=c.start_state(), settings=settings)
    b = simulate(registry.make("blf"), tab, x0=tab.start_state(), settings=settings)
    assert a.success and b.success
    assert np.max(np.abs(a.x - b.x)) < 1e-8
    batch = simulate_batch(
        [Run(registry.make("blf"), c, x0=c.start_state()),
         Run(registry.make("blf"), tab, x0=tab.start_state())],
        settings=settings,
    )  # fmt: skip
    m = b.metrics()
    np.testing.assert_allclose(batch.rmse[1], [m["rmse"][k] for k in AXES], rtol=1e-12)
    # the states agree to 1e-8 m / rad, so do the RMSEs (z and psi are ~1e-8 themselves)
    np.testing.assert_allclose(batch.rmse[0], batch.rmse[1], rtol=1e-6, atol=1e-9)


def test_batch_refuses_a_table_row_whose_header_does_not_fit_it():
    t = np.linspace(0.0, 1.0, 11)
    tab = Tabulated.from_samples(t, np.zeros((11, 3)) + [0.0, 0.0, 1.0], velocity=np.zeros((11, 3)))
    inputs = pack_runs([Run(registry.make("backstepping"), tab)])
    assert inputs.R.shape[1] == tab.pack().size > L.NR
    short = BatchInputs(P=inputs.P, C=inputs.C, R=inputs.R[:, :-1], y0=inputs.y0)
    with pytest.raises(ConfigError, match=r"R\[0\]"):
        simulate_arrays(short, settings=SimSettings(duration=0.01))
    bad = inputs.R.copy()
    bad[0, L.NR + 3] = bad[0, L.NR + 2]  # two equal breaks
    with pytest.raises(ConfigError, match="breaks"):
        simulate_arrays(BatchInputs(P=inputs.P, C=inputs.C, R=bad, y0=inputs.y0),
                        settings=SimSettings(duration=0.01))  # fmt: skip


def test_the_cuda_backend_refuses_a_table_reference(monkeypatch):
    import quadblf.sim.gpu

    monkeypatch.setattr(quadblf.sim.gpu, "require_cuda", lambda: None)  # as if a GPU were here
    t = np.linspace(0.0, 1.0, 11)
    tab = Tabulated.from_samples(t, np.zeros((11, 3)), velocity=np.zeros((11, 3)))
    inputs = pack_runs([Run(registry.make("backstepping"), tab)])
    with pytest.raises(ConfigError, match="table reference runs on 'cpu'"):
        simulate_arrays(inputs, settings=SimSettings(duration=0.01), backend="cuda")


def _write_csv(path, header, rows):
    path.write_text(
        ",".join(header)
        + "\n"
        + "\n".join(",".join(repr(float(v)) for v in r) for r in rows)
        + "\n"
    )
    return path


def test_a_csv_file_of_samples_through_a_config_file_and_the_cli(tmp_path, capsys):
    t = np.linspace(0.0, 12.0, 121)
    d = _circle(t, r=0.4, w=0.6, c=(0.0, 0.0, 1.0), phase=0.0)
    rows = np.column_stack([t, d[0], d[1], np.full(t.size, 0.1)])
    f = _write_csv(tmp_path / "circle.csv", ["t", "x", "y", "z", "vx", "vy", "vz", "yaw"], rows)
    ref = reference_from_dict({"type": "table", "file": str(f)})
    want = Tabulated.from_samples(t, d[0], velocity=d[1], yaw=np.full(t.size, 0.1))
    np.testing.assert_array_equal(ref.pack(), want.pack())
    assert ref == Tabulated(file=str(f)) and ref != want  # same table, other source
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[reference]\ntype = "table"\nfile = "{f}"\n[simulation]\nduration = 10.0\n')
    out = tmp_path / "run"
    assert main(["simulate", "--config", str(cfg), "--timeseries", "none", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed" and m["tracking"] == "converged"
    assert m["start"] == "reference"
    recorded = m["settings"]["reference"]
    assert recorded["type"] == "table" and recorded["file"] == str(f)
    assert reference_from_dict(recorded) == ref  # the digest still matches the file
    assert "tracking: converged" in capsys.readouterr().out
    out2 = tmp_path / "run2"  # the same through --trajectory-file
    argv = ["simulate", "--trajectory-file", str(f), "--duration", "10", "--timeseries", "none"]
    assert main([*argv, "--out", str(out2)]) == 0
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert m2["rmse"] == m["rmse"] and m2["settings"]["reference"] == recorded
    capsys.readouterr()
    assert main([*argv, "--trajectory", "circle", "--out", str(tmp_path / "run3")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trajectory_file" in err[0] and not (tmp_path / "run3").exists()
    rows[5, 1] += 1e-3  # the file changes: the recorded digest no longer matches
    _write_csv(f, ["t", "x", "y", "z", "vx", "vy", "vz", "yaw"], rows)
    with pytest.raises(ConfigError, match="reference.sha256"):
        reference_from_dict(recorded)


@pytest.mark.parametrize(
    ("header", "rows", "match"),
    [
        (["t", "x", "y"], [[0.0, 0.0, 0.0]] * 8, "column 'z'"),
        (["t", "x", "y", "z", "w"], [[0.0] * 5] * 8, "column 'w'"),
        (["t", "x", "y", "z"], [[float(i % 3), 0.0, 0.0, 1.0] for i in range(8)], "increasing"),
        (["t", "x", "y", "z"], [[0.1 * i, 0.0, 0.0, 1.0] for i in range(4)], "at least 6 samples"),
        (["t", "x", "y", "z", "ax", "ay", "az"], [[0.1 * i] + [0.0] * 6 for i in range(8)],
         "every derivative below"),
        (["t", "x", "y", "z"], [[0.1 * i, 0.0, float("nan"), 1.0] for i in range(8)], "y at t = 0"),
    ],
)  # fmt: skip
def test_bad_sample_files_are_refused_in_one_line(tmp_path, capsys, header, rows, match):
    f = _write_csv(tmp_path / "bad.csv", header, rows)
    with pytest.raises(ConfigError, match=match):
        Tabulated(file=str(f))
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[reference]\ntype = "table"\nfile = "{f}"\n')
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference.file" in err[0] and not out.exists()


def test_the_cli_asks_for_the_file_of_a_table(tmp_path, capsys):
    assert main(["simulate", "--trajectory", "table", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference.file" in err[0] and "CSV" in err[0]
    for bad in ({"t": [0, 1]}, None):
        with pytest.raises(ConfigError):
            Tabulated.from_samples([0.0, 1.0], bad)
    with pytest.raises(ConfigError, match="velocity"):
        Tabulated.from_samples([0.0, 1.0], np.zeros((2, 3)), velocity=np.zeros((3, 3)))


def test_an_environment_on_the_table_of_a_circle_is_the_environment_on_the_circle():
    gym = pytest.importorskip("gymnasium")
    import quadblf.envs  # noqa: F401  (registers the environments)

    c = Circle(radius=0.5, omega=0.5)
    t = np.linspace(0.0, 6.0, 61)
    s = c.evaluate(t)
    tab = Tabulated.from_samples(
        t, s.position, velocity=s.velocity, acceleration=s.acceleration, jerk=s.jerk, snap=s.snap
    )
    sim = SimSettings(duration=5.0, dt=1e-3, controller_rate=100.0)
    out = []
    for ref in (c, tab):
        env = gym.make("quadblf/MamboTrack-v0", action="residual", reference=ref, simulation=sim)
        obs, _ = env.reset(seed=3)
        total = 0.0
        for _ in range(200):
            obs, reward, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            total += float(reward)
        out.append((total, obs))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-9)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-6, atol=1e-6)
