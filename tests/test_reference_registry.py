"""The reference registry: a reference defined in this file, and nowhere else, is flown
by simulate, a batch mixing it with a built-in reference, a config file, the CLI and an
env; its derivatives match finite differences; broken references are refused in one
line naming their class.

This follows the recipe of docs/references.md ("Your own reference") once, with the
public names only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from quadblf import Backstepping, SimSettings, simulate
from quadblf.control import SE3
from quadblf.errors import ConfigError
from quadblf.references import (
    REFERENCES,
    YAW,
    Circle,
    Reference,
    Vec3,
    X,
    Y,
    Z,
    by_kind,
    kernel,
    reference_from_dict,
    register,
    unregister,
)
from quadblf.sim.batch import Run, simulate_batch

ROOT = Path(__file__).resolve().parents[1]

# --- a throwaway reference: a vertical figure-eight drifting along y, yaw a parabola ---
# x = x0 + A sin(w t), z = z0 + (A/2) sin(2 w t), y = y0 + v t, psi = q t^2


@kernel
def _bob_eval(p, t, r):
    x0, y0, z0, a, w, v, q = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    s, c = math.sin(w * t), math.cos(w * t)
    s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
    r[X] = x0 + a * s
    r[X + 1] = a * w * c
    r[X + 2] = -a * w**2 * s
    r[X + 3] = -a * w**3 * c
    r[X + 4] = a * w**4 * s
    r[Y] = y0 + v * t
    r[Y + 1] = v
    for k in range(2, 5):
        r[Y + k] = 0.0
    b = 0.5 * a
    r[Z] = z0 + b * s2
    r[Z + 1] = 2.0 * w * b * c2
    r[Z + 2] = -4.0 * w**2 * b * s2
    r[Z + 3] = -8.0 * w**3 * b * c2
    r[Z + 4] = 16.0 * w**4 * b * s2
    r[YAW] = q * t * t
    r[YAW + 1] = 2.0 * q * t
    r[YAW + 2] = 2.0 * q


@dataclass(frozen=True)
class Bob(Reference):
    """A vertical figure-eight drifting along y (a test's own reference)."""

    name = "bob"
    eval = staticmethod(_bob_eval)
    start: Vec3 = (0.0, 0.0, 1.0)
    amplitude: float = 0.3
    omega: float = 0.8
    drift: float = 0.05
    yaw_curvature: float = 0.002


def bob_closed_form(ref: Bob, t: np.ndarray) -> np.ndarray:
    """Position (n, 3) and yaw (n,) of the reference, from its formula."""
    x0, y0, z0 = ref.start
    a, w = ref.amplitude, ref.omega
    pos = np.stack(
        [x0 + a * np.sin(w * t), y0 + ref.drift * t, z0 + 0.5 * a * np.sin(2 * w * t)], axis=1
    )
    return pos, ref.yaw_curvature * t**2


@pytest.fixture(scope="module", autouse=True)
def registered():
    register(Bob)
    yield
    unregister("bob")


BOB = Bob(start=(0.1, -0.2, 0.8), amplitude=0.4, omega=0.9)
SHORT = SimSettings(duration=3.0)


def test_registered_by_name_with_a_kind_of_its_own():
    assert REFERENCES["bob"] is Bob
    assert Bob.kind >= 1000 and by_kind(Bob.kind) is Bob
    assert reference_from_dict({"type": "bob", "amplitude": 0.4}) == Bob(amplitude=0.4)
    assert reference_from_dict(BOB.to_dict()) == BOB
    with pytest.raises(ConfigError, match="reference.radius"):
        reference_from_dict({"type": "bob", "radius": 1.0})
    with pytest.raises(ConfigError, match=r"reference.start\[1\]"):
        Bob(start=(0.0, math.inf, 1.0))


def test_evaluate_is_the_closed_form_and_derivatives_match_finite_differences():
    ts = np.array([0.0, 0.37, 1.3, 4.1, 7.7, 12.9])
    s = BOB.evaluate(ts)
    pos, yaw = bob_closed_form(BOB, ts)
    assert np.allclose(s.position, pos, rtol=0, atol=1e-15)
    assert np.allclose(s.yaw, yaw, rtol=0, atol=1e-15)
    assert np.all(s.attitude == 0.0)
    h = 1e-5
    chain = ["position", "velocity", "acceleration", "jerk", "snap"]
    for lower, upper in zip(chain[:-1], chain[1:], strict=True):
        num = (getattr(BOB.evaluate(ts + h), lower) - getattr(BOB.evaluate(ts - h), lower)) / (
            2 * h
        )
        assert np.allclose(num, getattr(s, upper), rtol=1e-6, atol=1e-8), (lower, upper)
    for lower, upper in (("yaw", "yaw_rate"), ("yaw_rate", "yaw_acceleration")):
        num = (getattr(BOB.evaluate(ts + h), lower) - getattr(BOB.evaluate(ts - h), lower)) / (
            2 * h
        )
        assert np.allclose(num, getattr(s, upper), atol=1e-8), (lower, upper)


def test_simulate_flies_it_and_a_mixed_batch_gives_the_single_runs_bit_for_bit():
    x0 = BOB.start_state()
    single = simulate(SE3(), BOB, x0=x0, settings=SHORT)
    assert single.status.value == "completed"
    pos, yaw = bob_closed_form(BOB, single.t)
    ref = single.reference[:, [X, Y, Z]]
    assert np.allclose(ref, pos, rtol=0, atol=1e-15)  # the loop evaluated the closed form
    assert np.allclose(single.reference[:, YAW], yaw, rtol=0, atol=1e-15)
    err = np.abs(single.x[:, [8, 10, 6]] - pos)
    assert err[single.t > 2.0].max() < 0.02  # and the controller tracked it
    circle = simulate(SE3(), Circle(), x0=Circle().start_state(), settings=SHORT)
    other = simulate(Backstepping(), BOB, x0=x0, settings=SHORT)
    runs = [
        Run(SE3(), BOB, x0=x0),
        Run(SE3(), Circle(), x0=Circle().start_state()),
        Run(Backstepping(), BOB, x0=x0),
    ]
    batch = simulate_batch(runs, settings=SHORT, record="all")
    for i, res in enumerate((single, circle, other)):
        for name in ("x", "reference", "u", "controller_states"):
            assert np.array_equal(getattr(batch.result(i), name), getattr(res, name)), (i, name)
    online, recorded = batch.metrics(0)["rmse"], single.metrics()["rmse"]  # summed apart
    assert all(math.isclose(online[a], recorded[a], rel_tol=1e-12) for a in recorded)


def test_its_runs_are_rows_of_the_batch_table_and_of_the_reports_tables():
    """Flown in a batch, the reference's run is a row of the batch table with its own numbers,
    and, in a study of those runs, a row of the report's runs table and baselines' table
    (the same numbers, recomputed from the series) and an entry of its settings."""
    from quadblf.experiments.paper import baselines_table, summarize_runs
    from quadblf.experiments.report import _html_settings, _html_table

    sim = SimSettings(duration=1.0)
    runs = [Run(SE3(), BOB, x0=BOB.start_state()), Run(SE3(), Circle(), x0=Circle().start_state())]
    batch = simulate_batch(runs, settings=sim, record="all", threads=1)
    table = batch.to_dataframe()
    assert len(table) == 2 and table["status"].tolist() == ["completed", "completed"]
    single = simulate(SE3(), BOB, x0=BOB.start_state(), settings=sim).metrics()
    assert math.isclose(table["rmse_x"][0], single["rmse"]["x"], rel_tol=1e-12)
    assert not math.isclose(table["rmse_x"][0], table["rmse_x"][1], rel_tol=1e-3)  # not Circle's

    results = {"paper/bob": batch.result(0), "paper/circle": batch.result(1)}
    assert results["paper/bob"].settings["reference"]["type"] == "bob"
    manifest = {"runs": [{"key": k, "variant": "paper", "controller": "se3", "main": False,
                          "group": "baselines", "note": k, "settings": r.settings}
                         for k, r in results.items()]}  # fmt: skip
    rows = summarize_runs(manifest, results)
    measured = baselines_table(manifest, results, "paper")
    assert [r["run"] for r in rows] == ["paper/bob", "paper/circle"]
    for row in (rows[0], measured[0]):
        assert row["status"] == "completed"
        assert math.isclose(row["rmse_x"], single["rmse"]["x"], rel_tol=1e-12)
    html = _html_table(list(rows[0]), [list(r.values()) for r in rows])
    assert "<td>paper/<wbr>bob</td>" in html
    settings = "".join(_html_settings(lambda level, anchor, title: title, manifest))
    assert "&quot;type&quot;: &quot;bob&quot;" in settings


def test_copies_are_named_by_the_law_and_the_reference():
    from quadblf.references import reference_kernel, reference_sampler

    tag = SE3.kernels(Bob).tag
    assert tag.startswith("se3__bob_") and tag != SE3.kernels().tag
    assert SE3.kernels(Circle) is SE3.kernels()  # a built-in reference: the law's own copies
    assert reference_sampler(Circle) is reference_kernel
    assert reference_sampler(Bob) is not reference_kernel


# --- mistakes in a reference class: one line naming the class ----------------------------


@kernel
def _yaw_forgotten(p, t, r):
    for k in range(15):  # the position's 15 slots, none of the yaw's
        r[k] = 0.0


@kernel
def _past_the_end(p, t, r):
    _bob_eval(p, t, r)
    r[24] = 1.0  # one slot past the sample (numba does not check bounds)


@kernel
def _not_finite(p, t, r):
    _bob_eval(p, t, r)
    r[Z + 4] = 1.0 / p[7]  # p[7] = 0: the snap of z is infinite


def _uncompiled():
    if not hasattr(_bob_eval, "py_func"):
        pytest.skip("run as Python (NUMBA_DISABLE_JIT=1): nothing is compiled")
    return _bob_eval.py_func


def _bob_with(eval_fn, name="broken", **namespace):
    cls = type(
        "Broken",
        (Bob,),
        {"name": name, "eval": staticmethod(eval_fn) if eval_fn else None, **namespace},
    )
    cls.__qualname__ = "Broken"
    return dataclass(frozen=True)(cls)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: _bob_with(None), r"Broken\.eval .*compiled f\(p, t, r\)"),
        (lambda: _bob_with(_uncompiled()), r"Broken\.eval .*decorate it with"),
        (lambda: _bob_with(_yaw_forgotten), r"Broken\.eval .*r\[YAW, YAW \+ 1, YAW \+ 2\]"),
        (lambda: _bob_with(_past_the_end), r"Broken\.eval .*(past the end of p or r|past r\[23\])"),
        (lambda: _bob_with(_not_finite), r"Broken\.eval .*r\[Z \+ 4\] at t = 0 s not finite"),
        (lambda: _bob_with(_bob_eval, name="Bad Name"), r"Broken\.name .*lower-case identifier"),
        (lambda: _bob_with(_bob_eval, name="circle"), r"Broken\.name .*Circle has it"),
        (lambda: type("Broken", (Reference,), {"name": "broken"}), r"Broken .*@dataclass"),
    ],
    ids=["no eval", "not compiled", "yaw forgotten", "past the end", "not finite", "bad name",
         "name taken", "not a dataclass"],
)  # fmt: skip
def test_broken_references_are_refused_in_one_line_naming_the_class(make, match):
    cls = make()
    with pytest.raises(ConfigError, match=match) as err:
        register(cls)
    assert "\n" not in str(err.value)
    assert "broken" not in REFERENCES and REFERENCES["circle"] is Circle


def test_an_unregistered_reference_is_refused_before_anything_runs():
    @dataclass(frozen=True)
    class Stray(Bob):
        name = "stray"

    Stray.kind = -1
    with pytest.raises(ConfigError, match="registered reference class"):
        simulate(SE3(), Stray(), settings=SHORT)
    with pytest.raises(ConfigError, match="registered reference class"):
        Run(SE3(), Stray())

    @dataclass(frozen=True)
    class OwnEval(Bob):  # Bob's kind, another eval: it would fly Bob's compiled copies
        eval = staticmethod(_not_finite)

    with pytest.raises(ConfigError, match="OwnEval"):
        Run(SE3(), OwnEval())

    @dataclass(frozen=True)
    class Tweaked(Bob):  # a subclass keeping the registered class's eval flies as it
        amplitude: float = 0.1

    assert Run(SE3(), Tweaked()).reference == Tweaked()


# --- every door: config, sweep, CLI (its --plugin), env ----------------------------------


def test_config_and_sweep_name_it(tmp_path):
    from quadblf.config import load_config
    from quadblf.sweep import parse_sweep

    f = tmp_path / "run.toml"
    f.write_text('[controller]\ntype = "se3"\n[reference]\ntype = "bob"\namplitude = 0.4\n')
    assert load_config(f).reference == Bob(amplitude=0.4)
    spec = parse_sweep(
        {
            "sweep": {"runs": 2},
            "controllers": [{"type": "se3"}],
            "scenario": {"reference": {"type": "bob", "omega": 0.5}},
        }
    )
    assert spec.reference == Bob(omega=0.5)


def test_the_example_plugin_from_the_cli(tmp_path, monkeypatch):
    import json

    from quadblf.cli import main

    monkeypatch.chdir(ROOT)
    out = tmp_path / "o"
    argv = ["--plugin", "examples/custom_reference.py", "simulate", "--controller", "se3"]
    try:
        assert main([*argv, "--trajectory", "lissajous", "--duration", "2", "--out", str(out)]) == 0
    finally:
        unregister("lissajous")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "completed"
    assert metrics["rmse"]["x"] < 0.01


def test_an_env_flies_it_as_simulate_does():
    from quadblf.envs import MamboTrackEnv

    sim = SimSettings(duration=1.0, dt=1e-3, controller_rate=100.0)
    env = MamboTrackEnv(action="residual", controller=SE3(), simulation=sim, reference=BOB,
                        x0_spread={})  # fmt: skip
    _, info = env.reset(seed=1)
    states = [info["state"]]
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
        states.append(info["state"])
        if term or trunc:
            break
    res = simulate(SE3(), BOB, settings=sim, x0=states[0])
    np.testing.assert_allclose(np.array(states), res.x[::10], rtol=1e-12, atol=1e-12)


def test_its_gpu_kernel_compiles_to_ptx():
    """The CUDA batch kernel with the reference's eval bound in (its ``p = R[1:]`` view of
    the run's NR registers included) compiles for the device (docs/gpu.md)."""
    pytest.importorskip("numba_cuda")
    from quadblf.sim import gpu

    ptx = gpu.compile_ptx("se3", cc=(9, 0), reference=Bob)
    assert ".target sm_90" in ptx and ".entry" in ptx
    assert "_bob_eval" in ptx  # the reference's own function, called by the loop


def test_custom_reference_example_runs():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "examples/custom_reference.py", "8"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr
    lines = dict(
        (k.strip(), v.strip()) for k, v in (ln.split(":", 1) for ln in out.stdout.splitlines())
    )
    assert lines["lissajous"].startswith("completed"), out.stdout
    assert lines["circle"].startswith("completed"), out.stdout
