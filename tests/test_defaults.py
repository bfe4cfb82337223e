"""Out of the box: recommended presets, starts on the reference, tracking verdicts, and
one-line refusals of bad starts, presets and preset files."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from quadblf import PlantSettings, SimSettings, simulate
from quadblf.cli import main
from quadblf.control import registry
from quadblf.references import REFERENCES, Circle, Lemniscate, PaperTrajectory
from quadblf.results.metrics import tracking_verdict
from quadblf.sim.batch import Run, simulate_batch

BUILT_IN = ("paper", "hover", "step", "circle", "helix", "lemniscate")


@pytest.fixture(scope="module")
def limits_config(tmp_path_factory):
    f = tmp_path_factory.mktemp("cfg") / "limits.toml"
    f.write_text("[plant]\nrotor_saturation = true\n")
    return f


# the host controllers (an MPC solve at each of 1500 samples) fly 10 s, enough to converge
HOST_DURATION = ["--duration", "10"]


@pytest.mark.slow
@pytest.mark.parametrize("controller", registry.names())
def test_every_controller_flies_every_reference_with_its_defaults_through_the_cli(
    controller, limits_config, tmp_path, capsys
):
    host = registry.get(controller).runs_on == "host"
    for ref in BUILT_IN:
        out = tmp_path / ref
        argv = ["simulate", "--controller", controller, "--trajectory", ref]
        argv += HOST_DURATION if host else []
        argv += ["--config", str(limits_config), "--timeseries", "none", "--out", str(out)]
        assert main(argv) == 0
        m = json.loads((out / "metrics.json").read_text())
        assert m["settings"]["plant"]["rotor_saturation"] is True
        assert m["status"] == "completed", (controller, ref, m["message"])
        assert m["tracking"] == "converged", (controller, ref, m["max_abs_error"])
        assert m["start"] == ("origin" if ref == "paper" else "reference")
        cls = registry.get(controller)
        assert m["gains_source"] == f"preset {cls.default_preset}"
        assert not (out / "timeseries.csv").exists()
        summary = capsys.readouterr().out
        assert "tracking: converged" in summary


@pytest.mark.slow
@pytest.mark.parametrize("controller", registry.names())
def test_every_controller_tracks_without_rotor_limits_too(controller):
    host = registry.get(controller).runs_on == "host"
    settings = SimSettings(duration=10.0) if host else None
    for ref in BUILT_IN:
        reference = REFERENCES[ref]()
        x0 = None if ref == "paper" else reference.start_state()
        r = simulate(registry.make(controller), reference, x0=x0, settings=settings)
        assert r.metrics()["tracking"] == "converged", (controller, ref)


def test_the_paper_gains_failures_stay_visible(tmp_path, capsys):
    from quadblf.cli import EXIT_RUN_FAILED

    out = tmp_path / "a"
    argv = ["simulate", "--controller", "adaptive", "--gains", "paper", "--out", str(out)]
    assert main(argv) == EXIT_RUN_FAILED  # diverged: a status a script sees (issue 25)
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"  # it reaches 30 s ...
    assert m["tracking"] == "diverged"  # ... having flown away
    assert max(m["max_abs_error"][a] for a in "xy") > 2.0
    assert "tracking: diverged" in capsys.readouterr().out


def test_start_on_the_reference_is_the_reference_at_t0():
    for ref in (Circle(radius=0.7, phase=0.3), Lemniscate(), PaperTrajectory()):
        x = ref.start_state()
        h = 1e-6
        a, b = ref.evaluate(h), ref.evaluate(-h)
        s = ref.evaluate(0.0)
        # position and yaw from the reference; velocities by central differences
        np.testing.assert_allclose(x[[8, 10, 6]], s.position[0], atol=0)
        v = (a.position[0] - b.position[0]) / (2 * h)
        np.testing.assert_allclose(x[[9, 11, 7]], v, atol=1e-7)
        assert x[4] == s.yaw[0]
        assert x[0] == x[2] == 0.0


def test_tracking_verdict_rules():
    # converged iff the error stays below tol over the last fifth
    assert tracking_verdict("completed", 30.0, 24.0, 1.0) == "converged"
    assert tracking_verdict("completed", 30.0, 24.01, 1.0) == "not_converged"
    assert tracking_verdict("completed", 30.0, None, 1.0) == "not_converged"
    assert tracking_verdict("completed", 30.0, math.nan, 0.5) == "not_converged"
    assert tracking_verdict("completed", 30.0, 1.0, 2.5) == "diverged"
    assert tracking_verdict("completed", 30.0, 1.0, math.nan) == "diverged"
    assert tracking_verdict("tilt_limit", 3.4, None, 0.1) == "diverged"
    assert tracking_verdict("non_finite", 3.4, None, 0.1) == "diverged"
    assert tracking_verdict("barrier_left", 3.4, 1.0, 0.1) == "not_converged"


def test_tracking_verdict_from_the_series_and_from_the_batch_agree():
    plant = PlantSettings(rotor_saturation=True)
    runs = [
        Run(registry.make("blf"), Circle(), plant=plant, x0=Circle().start_state()),
        Run(registry.make("adaptive", "paper"), plant=plant),
        Run(registry.make("backstepping"), Circle(), plant=plant, x0=np.zeros(12)),  # origin
    ]
    settings = SimSettings(duration=12.0)
    out = simulate_batch(runs, settings=settings)
    for i, run in enumerate(runs):
        single = simulate(
            run.controller, run.reference, plant=run.plant, settings=settings, x0=run.x0
        )
        m = single.metrics()
        assert out.metrics(i)["tracking"] == m["tracking"]
        # the verdict recomputed here from the series: max |e| over the last fifth
        late = single.t >= 0.8 * single.t_end
        e = np.sqrt(sum(single.tracking_error(a) ** 2 for a in "xyz"))[late]
        big = max(np.max(np.abs(single.tracking_error(a))) for a in "xyz") > 2.0
        expect = (
            "diverged"
            if single.status.value in ("non_finite", "tilt_limit") or big
            else "converged"
            if single.status.value == "completed" and np.all(e < 0.05)
            else "not_converged"
        )
        assert m["tracking"] == expect
    assert list(out.to_dataframe()["tracking"]) == [out.metrics(i)["tracking"] for i in range(3)]


# --- one line, exit 2, nothing written ------------------------------------------------------


def _refused(argv, tmp_path, capsys, needle):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists()


def test_a_start_outside_a_barrier_is_one_line(tmp_path, capsys):
    argv = ["simulate", "--controller", "blf", "--gains", "paper", "--trajectory", "circle"]
    _refused([*argv, "--start", "origin"], tmp_path, capsys, "initial phi error")
    err_fields = ("--start reference", "[constraints] phi", "another controller")
    out = tmp_path / "o"
    main([*argv, "--start", "origin", "--out", str(out)])
    msg = capsys.readouterr().err
    assert all(f in msg for f in err_fields)
    assert "(-0.3142, 0.3142) rad" in msg


def test_a_start_outside_a_barrier_is_one_line_before_any_compile(tmp_path):
    # a fresh process with an empty kernel cache: the start is refused before the notice
    # that the simulator compiles (and before it compiles)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    argv = ["simulate", "--controller", "blf", "--gains", "paper", "--trajectory", "circle"]
    out = tmp_path / "o"
    p = subprocess.run(
        [sys.executable, "-m", "quadblf", *argv, "--start", "origin", "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "initial phi error" in lines[0], lines
    assert p.stdout == "" and not out.exists()


def test_a_bad_preset_name_is_one_line(tmp_path, capsys):
    _refused(
        ["simulate", "--controller", "blf", "--gains", "fast"], tmp_path, capsys, "paper, mambo"
    )


def test_bad_preset_files_are_one_line(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text('controller = "se3"\n[gains]\nkx_xy = 5.0\n')
    _refused(["simulate", "--controller", "blf", "--gains", str(f)], tmp_path, capsys, "'blf'")
    f.write_text("[gains]\nk99 = 1.0\n")
    _refused(["simulate", "--controller", "blf", "--gains", str(f)], tmp_path, capsys, "k99")
    f.write_text("[gains\n")
    _refused(["simulate", "--controller", "blf", "--gains", str(f)], tmp_path, capsys, "TOML")
    missing = str(tmp_path / "none.toml")
    _refused(["simulate", "--controller", "blf", "--gains", missing], tmp_path, capsys, "none.toml")


def test_a_preset_file_starts_from_its_preset(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text('controller = "blf"\npreset = "mambo"\n[gains]\nk2 = 50.0\n')
    out = tmp_path / "o"
    argv = ["simulate", "--controller", "blf", "--gains", str(f), "--duration", "1"]
    assert main([*argv, "--timeseries", "none", "--out", str(out)]) == 0
    g = json.loads((out / "metrics.json").read_text())["settings"]["controller"]["gains"]
    expected = {**registry.get("blf").presets["mambo"].to_dict(), "k2": 50.0}
    assert g == expected


def test_gains_lists_every_preset(capsys):
    assert main(["gains"]) == 0
    text = capsys.readouterr().out
    for name in registry.names():
        cls = registry.get(name)
        assert text.count(f"{cls.default_preset} (default)") >= 1
        for preset in cls.presets:
            assert preset in text
    assert main(["gains", "blf"]) == 0
    assert "557.3" in capsys.readouterr().out  # BLF_MAMBO_GAINS.k1 = 55 / (pi/10)^2


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    from quadblf import __version__

    assert capsys.readouterr().out.strip() == f"quadblf {__version__}"


def test_parquet_timeseries_round_trips_exactly(tmp_path):
    from quadblf.results.result import load_result

    r = simulate(registry.make("pid"), Circle(), settings=SimSettings(duration=2.0))
    r.save(tmp_path / "p", timeseries="parquet")
    back = load_result(tmp_path / "p")
    assert np.array_equal(back.x, r.x) and np.array_equal(back.u_applied, r.u_applied)
    assert not (tmp_path / "p" / "timeseries.csv").exists()
    r.save(tmp_path / "p", timeseries="csv")  # replaces the parquet file
    assert not (tmp_path / "p" / "timeseries.parquet").exists()
    np.testing.assert_allclose(load_result(tmp_path / "p").x, r.x, rtol=1e-8, atol=1e-12)


@pytest.mark.slow
def test_a_cold_compile_is_announced_and_ticks(tmp_path):
    """With an empty numba cache the CLI says it compiles, ticks every 4 s, then not again;
    a later cold compile is estimated from the first one's time."""
    import os
    import re
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    argv = [sys.executable, "-m", "quadblf.cli", "simulate", "--controller", "pid"]
    argv += ["--duration", "1", "--timeseries", "none", "--out", str(tmp_path / "o")]
    first = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "compiling the simulator of pid" in first.stderr
    took = float(re.search(r"compiled in ([0-9.]+) s", first.stderr).group(1))
    ticks = first.stderr.count("... compiling,")
    assert ticks >= int(took // 4.0) - 1  # no stretch much over 4 s without a line
    second = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0 and "compiling" not in second.stderr
    # the first notice had no number to give; the next cold compile's is the one measured
    assert "no estimate yet: the first compile of its kind here" in first.stderr
    for f in [*(tmp_path / "cache").rglob("*.nbi"), *(tmp_path / "cache").rglob("*.nbc")]:
        f.unlink()
    third = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert third.returncode == 0, third.stderr
    said = re.search(r"about ([0-9]+) s: the last compile here took ([0-9.]+) s", third.stderr)
    assert said is not None, third.stderr
    assert float(said.group(2)) == took and abs(int(said.group(1)) - took) <= 0.51
