"""Bad input, round two (issue 30): the commands and API added since the first round.

Each check of issue 30 is tried as the issue found it (the case that used to pass
or crash) and, where natural, as a property over many inputs (hypothesis,
seeded in CI as ``tests/test_fuzz.py`` is; ``QUADBLF_FUZZ_SCALE`` multiplies the
budgets). Everything here is refused before any simulation is compiled or run,
so the file takes seconds.
"""

import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from quadblf import PlantSettings
from quadblf.control import registry
from quadblf.errors import ConfigError, check_array
from quadblf.references import PaperTrajectory
from quadblf.sim.batch import Run
from quadblf.sim.single import simulate
from quadblf.tune.spec import GAIN_BOUNDS, MAX_GENERATION_RUNS, parse_tune
from tests.test_fuzz import budget  # one fuzz budget for both rounds


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert len(text.splitlines()) == 1 and text.isprintable(), repr(text)
    return text


# -- item 5: types at the boundary ----------------------------------------------------

BAD_STATES = [
    pytest.param({"phi": 0.1}, id="dict"),
    pytest.param(np.zeros(12) + 0j, id="complex-zero-imag"),
    pytest.param(np.full(12, 1j), id="complex"),
    pytest.param(np.zeros((12, 1)), id="shape-12x1"),
    pytest.param(np.zeros(11), id="eleven"),
    pytest.param([0.0] * 11 + ["0.5"], id="a-string-inside"),
    pytest.param([True] * 12, id="bools"),
    pytest.param([0.0] * 11 + [10**400], id="huge-int"),
    pytest.param([0.0] * 11 + [[0.0]], id="ragged"),
    pytest.param(b"000000000000", id="bytes"),
]


@pytest.mark.parametrize("x0", BAD_STATES)
def test_simulate_and_run_refuse_bad_x0_naming_it(x0) -> None:
    with pytest.raises(ConfigError, match=r"^x0 = ") as exc:
        simulate(registry.make("backstepping"), x0=x0)
    one_line(exc.value)
    with pytest.raises(ConfigError, match=r"^x0 = "):
        Run(registry.make("backstepping"), PaperTrajectory(), x0=x0)


def test_simulate_refuses_a_string_x0_that_is_no_rule() -> None:
    with pytest.raises(ConfigError, match=r"^x0 = 'mambo'"):
        simulate(registry.make("backstepping"), x0="mambo")


@pytest.mark.parametrize("name", registry.names())
def test_controllers_refuse_gains_none_dict_and_nominal_string(name: str) -> None:
    cls = registry.get(name)
    for bad in (None, {"k1": 1.0}, 3.0):
        with pytest.raises(ConfigError, match=r"^gains = "):
            cls(gains=bad)
    with pytest.raises(ConfigError, match=r"^nominal = 'mambo'"):
        cls(nominal="mambo")
    assert cls().gains is not None  # the default still builds


def test_noise_std_has_its_documented_length() -> None:
    for bad in ([], np.zeros(0), [0.01] * 11, [0.01] * 13):
        with pytest.raises(ConfigError, match=r"^plant\.noise_std = "):
            PlantSettings(noise_std=bad)
    assert PlantSettings(noise_std=()).noise_std == ()  # the default: none
    assert PlantSettings(noise_std={}).noise_std == ()
    assert PlantSettings(noise_std=[0.01] * 12).noise_std == (0.01,) * 12


hostile_element = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**400), 10**400),
    st.complex_numbers(),
    st.booleans(),
    st.text(max_size=3),
    st.none(),
)
hostile_array = st.one_of(
    st.lists(hostile_element, max_size=14),
    st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12),
    st.lists(st.lists(st.floats(-1.0, 1.0), max_size=2), max_size=13),
    st.integers(0, 13).map(lambda n: np.zeros(n)),
    st.sampled_from(
        [np.zeros((12, 1)), np.zeros(12, dtype=complex), np.zeros(12, dtype=bool), "x", {}]
    ),
    st.dictionaries(st.text(max_size=3), hostile_element, max_size=3),
)


@budget(300)
@given(hostile_array, st.booleans())
def test_check_array_returns_real_arrays_of_the_shape_or_one_config_error(value, finite) -> None:
    try:
        out = check_array("x0", value, (12,), finite=finite)
    except ConfigError as exc:
        event("refused")
        assert exc.field == "x0"
        one_line(exc)
        return
    event("accepted")
    assert out.shape == (12,) and out.dtype == np.float64
    assert not finite or np.all(np.isfinite(out))
    given_array = np.asarray(value)  # what was accepted was 12 real numbers, not converted
    assert given_array.shape == (12,) and given_array.dtype.kind in "iufO"
    assert all(
        isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
        for v in given_array.tolist()
    )
    np.testing.assert_array_equal(out, np.asarray(value, dtype=float))


# -- item 5 and item 1: tune bounds and the size of a generation --------------------


def tune_data(bounds=None, population=5, runs=2, n_refs=1, validation_runs=2) -> dict:
    data: dict = {
        "tune": {"budget": max(15, population), "population": population, "runs": runs},
        "scenario": {"references": [{"type": "paper"}] * n_refs, "duration": 1.0},
        "validation": {"references": [{"type": "helix"}], "runs": validation_runs},
    }
    if bounds is not None:
        data["controllers"] = {"blf": {"tune": ["k1"], "bounds": {"k1": bounds}}}
    return data


def test_tune_refuses_bounds_1e_300_to_1e300_before_anything() -> None:
    with pytest.raises(ConfigError, match=r"^controllers\.blf\.bounds\.k1 = .*1e-12") as exc:
        parse_tune(tune_data([1e-300, 1e300]))
    one_line(exc.value)


def test_tune_bounds_of_a_gain_that_may_be_zero_are_bounded_too() -> None:
    data = tune_data()
    data["tune"]["controllers"] = ["pid"]
    data["controllers"] = {"pid": {"tune": ["ki_xy"], "bounds": {"ki_xy": [0.0, 1e13]}}}
    with pytest.raises(ConfigError, match=r"^controllers\.pid\.bounds\.ki_xy = .*low bound of 0"):
        parse_tune(data)
    data["controllers"]["pid"]["bounds"]["ki_xy"] = [0.0, 8.0]
    assert parse_tune(data).searches[0].low[0] == 0.0


bound = (
    st.floats(-16.0, 16.0).map(lambda e: 10.0**e)  # log-uniform: both sides of the limits
    | st.floats(0.0, 1e300)
    | st.sampled_from([1e-12, 1e12, 5e-13, 2e12, 0.0, 1e-300, 1e300, 3000.0])
)


K1 = registry.get("blf").default_gains().k1  # bounds must hold the start value
around_start = st.tuples(st.floats(-1.0, 16.0), st.floats(-1.0, 16.0)).map(
    lambda ab: (K1 * 10.0 ** -ab[0], K1 * 10.0 ** ab[1])
)


@budget(150)
@given(st.tuples(bound, bound) | around_start)
def test_accepted_tune_bounds_lie_in_the_documented_range_and_map_to_finite_gains(b) -> None:
    try:
        spec = parse_tune(tune_data(list(b)))
    except ConfigError as exc:
        event("refused")
        one_line(exc)
        return
    event("accepted")
    lo, hi = GAIN_BOUNDS
    search = spec.searches[0]
    assert lo <= search.low[0] < search.high[0] <= hi
    for u in (0.0, 0.5, 1.0, -0.5, 1.5):  # the optimisers may step outside the unit cube
        k1 = search.from_unit(np.array([u]))["k1"]
        assert math.isfinite(k1) and k1 > 0.0


@budget(60)
@given(st.integers(5, 10_000), st.integers(1, 100_000), st.integers(1, 4))
def test_a_tune_generation_is_bounded_before_its_scenarios_are_built(population, runs, n_refs):
    data = tune_data(population=population, runs=runs, n_refs=n_refs)
    data["tune"]["budget"] = population
    n = population * runs * n_refs
    if n <= MAX_GENERATION_RUNS:
        spec = parse_tune(data)
        assert spec.population * spec.runs * len(spec.scenarios) == n
        event("accepted")
    else:
        with pytest.raises(ConfigError, match=r"^tune\.runs = .*runs per generation") as exc:
            parse_tune(data)
        one_line(exc.value)
        event("refused")


def test_the_tune_of_issue_30_is_refused_in_one_line() -> None:
    # 1e9 runs per generation ran 4 minutes with no output before round two
    data = tune_data(population=10_000, runs=100_000)
    data["tune"]["budget"] = 10_000
    with pytest.raises(ConfigError, match=r"10000 x 100000 x 1 = 1e\+09"):
        parse_tune(data)
    with pytest.raises(ConfigError, match=r"^validation\.runs = "):
        parse_tune(tune_data(validation_runs=100_000))


# -- item 1: work bounded before it starts ----------------------------------------------


def run_cli(argv: list[str]) -> tuple[int, str]:
    """``main(argv)``'s exit status and stderr (the first round's helper)."""
    from tests.test_fuzz import _run_cli

    return _run_cli(argv)


def one_cli_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadblf: error: "), err
    assert lines[0].isprintable(), repr(lines[0])
    return lines[0]


def test_simulate_counts_the_time_series_it_writes_not_only_the_record(
    tmp_path, monkeypatch
) -> None:
    from quadblf.control.base import Controller
    from quadblf.sim.settings import SimSettings
    from quadblf.sim.single import check_record_size

    def reached(*args, **kwargs):  # past the guard: fail here, not after 18 GB
        raise AssertionError("the run was started")

    monkeypatch.setattr(Controller, "initial_state", reached)
    monkeypatch.setattr("quadblf.budget.machine_memory", lambda: 16e9)  # the issue's 18.3 GB

    # issue 30: --dt 1e-6 --duration 6.5 passed the guard (a 3.95 GB record), then peaked
    # at 18.3 GB while writing its CSV and ended in a MemoryError traceback
    settings = SimSettings(dt=1e-6, duration=6.5)
    assert check_record_size(registry.make("backstepping"), settings) == 6_500_001
    with pytest.raises(ConfigError, match=r"^simulation\.duration = 6\.5 .*csv time series"):
        check_record_size(registry.make("backstepping"), settings, timeseries="csv")
    out = tmp_path / "out"
    rc, err = run_cli(["simulate", "--dt", "1e-6", "--duration", "6.5", "--out", str(out)])
    assert rc == 2 and "record_every >= " in one_cli_line(err)
    assert not out.exists()


@pytest.mark.parametrize("machine", [5e7, 1e12])
def test_the_advised_record_every_fits(monkeypatch, machine) -> None:
    from dataclasses import replace

    from quadblf.sim.settings import SimSettings
    from quadblf.sim.single import check_record_size

    monkeypatch.setattr("quadblf.budget.machine_memory", lambda: machine)
    ctrl = registry.make("blf")
    settings = SimSettings(duration=30.0)  # a record of 18 MB, 200 MB with its CSV
    limit = 1e9 if machine < 1e9 else 1e7  # the machine, or max_record_bytes, refuses
    for ts in ("csv", "parquet", "compact"):
        with pytest.raises(ConfigError) as exc:
            check_record_size(ctrl, settings, limit, timeseries=ts)
        assert ("this machine" in str(exc.value)) == (machine < 1e9)
        keep = int(str(exc.value).split("record_every >= ")[1].split()[0])
        assert check_record_size(ctrl, replace(settings, record_every=keep), limit, timeseries=ts)


@pytest.mark.parametrize(
    "fps, speed, field",
    [(15, 1e-9, "--speed"), (100_000, 1.0, "--fps"), (15, 0.01, "--speed"), (0, 1.0, "--fps")],
)
def test_animate_counts_frames_and_gif_memory_before_drawing(fps, speed, field) -> None:
    from quadblf.animation import check_animation

    with pytest.raises(ConfigError, match=rf"^{field} = ") as exc:
        check_animation(
            30.0, fps=fps, speed=speed, gif=True, dpi=100, fields=("--fps", "--speed", "--dpi")
        )
    one_line(exc.value)
    assert check_animation(30.0, fps=15, speed=1.0, gif=True, dpi=100) == 451


@budget(200)
@given(
    st.floats(0.0, 100.0),
    st.integers(1, 200) | st.sampled_from([10**5, 10**9]),
    st.floats(1e-12, 100.0) | st.sampled_from([1e-9, 0.1, 3.0]),
)
def test_frame_count_is_the_number_of_frames_and_is_bounded(t_end, fps, speed) -> None:
    from quadblf.animation import MAX_FRAMES, check_animation, frame_count, frame_times

    n = frame_count(t_end, fps=fps, speed=speed)
    if n <= MAX_FRAMES:
        event("drawn")
        assert len(frame_times(t_end, fps=fps, speed=speed)) == n
        assert check_animation(t_end, fps=fps, speed=speed, gif=False, dpi=100) == n
    else:
        event("refused")
        with pytest.raises(ConfigError, match="frames"):
            check_animation(t_end, fps=fps, speed=speed, gif=False, dpi=100)
        with pytest.raises(ConfigError, match="frames"):
            frame_times(t_end, fps=fps, speed=speed)


def test_a_vector_env_of_10_to_the_12_drones_is_refused_before_allocating() -> None:
    import tracemalloc

    from quadblf.envs import MamboTrackVectorEnv

    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match=r"^num_envs = 1000000000000 .*drones") as exc:
            MamboTrackVectorEnv(10**12)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    one_line(exc.value)
    assert peak < 50e6  # refused from the estimate, nothing of the fleet made


@pytest.mark.parametrize("command", ["simulate --config", "sweep", "tune", "certify", "--plugin"])
@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_a_fifo_device_or_folder_given_as_a_file_is_refused(tmp_path, command, kind) -> None:
    import subprocess
    import sys

    if kind == "fifo":
        path = tmp_path / "f.toml"
        os.mkfifo(path)
    elif kind == "folder":
        path = tmp_path / "d.toml"
        path.mkdir()
    else:
        path = Path("/dev/zero")
    out = tmp_path / "out"
    argv = [*command.split(), str(path), "--out", str(out)]
    if command == "--plugin":  # imported before the command (gains) parses its arguments
        argv = ["--plugin", str(path.with_suffix(".py")) if kind != "device" else str(path)]
        argv += ["gains"]
        if kind == "fifo":
            os.mkfifo(path.with_suffix(".py"))
        elif kind == "folder":
            path.with_suffix(".py").mkdir()
    # a child process, so that a read that blocks (the FIFO of issue 30) fails the test
    proc = subprocess.run(
        [sys.executable, "-m", "quadblf", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")},
    )
    assert proc.returncode == 2, proc.stderr
    line = one_cli_line(proc.stderr)
    assert {"fifo": "a FIFO", "folder": "not a folder", "device": "a device"}[kind] in line
    assert not out.exists()


# -- item 3: nothing written outside --out ---------------------------------------------


def tree(path: Path) -> dict[str, bytes | None]:
    """Every file (its bytes) and folder (None) under ``path``, links not followed."""
    return {
        str(p.relative_to(path)): (p.read_bytes() if p.is_file() and not p.is_symlink() else None)
        for p in sorted(path.rglob("*"))
    }


TUNE_FILE = """
[tune]
budget = 5
population = 5
runs = 1
[controllers.blf]
tune = ["k1"]
[scenario]
references = [{ type = "paper" }]
duration = 0.05
[validation]
references = [{ type = "helix" }]
runs = 1
"""


@pytest.mark.parametrize("planted", ["checkpoints", "checkpoints-dangling"])
def test_tune_refuses_a_link_planted_at_its_checkpoints(tmp_path, planted) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    out = tmp_path / "out"
    out.mkdir()
    target = elsewhere if planted == "checkpoints" else tmp_path / "nowhere"
    (out / "checkpoints").symlink_to(target, target_is_directory=True)
    spec_file = tmp_path / "t.toml"
    spec_file.write_text(TUNE_FILE)
    before_out, before_elsewhere = tree(out), tree(elsewhere)
    rc, err = run_cli(["tune", str(spec_file), "--out", str(out)])
    assert rc == 1 and "checkpoints" in one_cli_line(err) and "symbolic link" in err
    assert tree(out) == before_out and tree(elsewhere) == before_elsewhere
    assert not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("planted", ["tables", "paper/figures", "paper", "mambo/animations"])
def test_plot_refuses_links_planted_at_any_level_of_its_output_folders(tmp_path, planted):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    study = tmp_path / "study"
    study.mkdir()
    (study / "manifest.json").write_text("{}")
    link = study / planted
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(elsewhere, target_is_directory=True)
    before_study, before_elsewhere = tree(study), tree(elsewhere)
    rc, err = run_cli(["plot", str(study)])
    assert rc == 1 and "symbolic link" in one_cli_line(err) and planted in err
    assert tree(study) == before_study and tree(elsewhere) == before_elsewhere


def test_check_folders_refuses_what_ensure_dir_would_and_creates_nothing(tmp_path) -> None:
    from quadblf.errors import OutputFolderError
    from quadblf.files import check_folders, ensure_dir

    root = tmp_path / "out"
    (root / "a").mkdir(parents=True)
    (root / "a" / "file").write_text("x")
    (root / "link").symlink_to(tmp_path)
    check_folders(root, ["a/b/c", "new/deeper"])  # missing folders are fine
    assert sorted(p.name for p in root.rglob("*")) == ["a", "file", "link"]
    for rel in ("link", "link/x", "a/file", "a/file/y"):
        with pytest.raises(OutputFolderError):
            check_folders(root, [rel])
        with pytest.raises(OutputFolderError):
            ensure_dir(root / rel, root=root)
    assert ensure_dir(root / "a" / "b" / "c", root=root).is_dir()


# -- item 6: messages name what the user wrote -------------------------------------------

SCENARIO_KEYS = ["duration", "dt", "controller_rate", "rotor_saturation", "motor_time_constant"]


@budget(150)
@given(
    st.dictionaries(
        st.sampled_from([*SCENARIO_KEYS, "model"]),
        st.floats(allow_nan=True, allow_infinity=True)
        | st.sampled_from([-1.0, 0.0, 1e-9, 1e9, "30", True, [1.0], "x"]),
        min_size=1,
        max_size=3,
    )
)
def test_scenario_errors_name_the_scenario_keys_as_the_file_writes_them(scenario) -> None:
    from quadblf.sweep import parse_sweep

    for parse, table in ((parse_sweep, "scenario"), (parse_tune, "scenario")):
        try:
            parse({"scenario": dict(scenario)})
        except ConfigError as exc:
            event("refused")
            one_line(exc)
            # never simulation.* or plant.*, keys a sweep or tune file does not have
            assert exc.field.split(".")[0] == table, exc.field
            assert exc.field.split(".")[1].split(" ")[0] in [*SCENARIO_KEYS, "model"]
        else:
            event("accepted")


def test_reference_errors_name_the_table_and_index_the_file_writes() -> None:
    from quadblf.sweep import parse_sweep

    bad = {"type": "circle", "radius": -1.0}
    with pytest.raises(ConfigError, match=r"^scenario\.reference\.radius = -1\.0"):
        parse_sweep({"scenario": {"reference": bad}})
    with pytest.raises(ConfigError, match=r"^scenario\.references\[1\]\.radius = "):
        parse_tune({"scenario": {"references": [{"type": "paper"}, bad]}})
    with pytest.raises(ConfigError, match=r"^validation\.references\[0\]\.radius = "):
        parse_tune({"validation": {"references": [bad]}})


def test_a_preset_file_is_named_as_the_user_gave_it(tmp_path) -> None:
    from quadblf.config import build_config
    from quadblf.sweep import parse_sweep

    missing = str(tmp_path / "gone.toml")
    with pytest.raises(ConfigError, match=r"^gains\.preset = "):
        build_config({"controller": {"type": "blf"}, "gains": {"preset": missing}})
    with pytest.raises(ConfigError, match=r"^--gains = "):
        build_config({}, gains=missing)
    with pytest.raises(ConfigError, match=r"^controllers\[0\]\.preset = "):
        parse_sweep({"controllers": [{"type": "blf", "preset": missing}]})
    out = tmp_path / "o"
    rc, err = run_cli(["simulate", "--config", str(_config(tmp_path, missing)), "--out", str(out)])
    assert rc == 2 and one_cli_line(err).startswith("quadblf: error: gains.preset = ")
    assert not out.exists()


def test_an_unknown_preset_name_is_named_as_the_user_gave_it(tmp_path) -> None:
    # the registry's default name is "gains.preset"; --gains NAME is what the user wrote
    from quadblf.config import build_config

    with pytest.raises(ConfigError, match=r"^--gains = 'nope'"):
        build_config({}, gains="nope")
    with pytest.raises(ConfigError, match=r"^gains\.preset = 'nope'"):
        build_config({"gains": {"preset": "nope"}})
    out = tmp_path / "o"
    rc, err = run_cli(["simulate", "--gains", "nope", "--out", str(out)])
    assert rc == 2 and one_cli_line(err).startswith("quadblf: error: --gains = 'nope'")
    assert not out.exists()


def _config(tmp_path: Path, preset: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(f'[controller]\ntype = "blf"\n[gains]\npreset = "{preset}"\n')
    return p


def test_a_writer_s_full_disk_error_names_the_destination(tmp_path) -> None:
    import errno

    from quadblf.files import atomic_file

    dest = tmp_path / "flight.gif"
    with pytest.raises(OSError) as exc:  # what Pillow raises on a full disk: no file name
        with atomic_file(dest, suffix=".gif") as tmp:
            tmp.write_bytes(b"GIF89a")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(dest)
    assert list(tmp_path.iterdir()) == []  # nothing left, the temporary file removed


def test_a_library_warning_reaches_the_terminal_as_one_line(monkeypatch) -> None:
    import warnings

    import quadblf.cli as cli

    def warns(args):
        warnings.warn("Data has no positive values", UserWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(cli, "_cmd_gains", warns)
    rc, err = run_cli(["gains"])
    assert rc == 0
    assert err.splitlines() == ["quadblf: warning: Data has no positive values"], err
    assert warnings.showwarning is not cli._one_line_warning  # put back


@pytest.mark.parametrize("rmse_y", [[0.0, 0.0], [np.nan, np.nan], [0.02, 0.03]])
def test_rmse_panels_of_a_short_sweep_are_drawn_without_warning(rmse_y) -> None:
    import warnings

    import pandas as pd
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from quadblf.sweep.summary import plot_rmse_distributions

    done = "completed" if not np.isnan(rmse_y[0]) else "tilt_limit"
    table = pd.DataFrame(
        {
            "controller": ["blf", "pid"],
            "status": [done, done],
            "rmse_x": [0.1, 0.2] if done == "completed" else [np.nan] * 2,
            "rmse_y": rmse_y,
            "rmse_z": [0.1, 0.2] if done == "completed" else [np.nan] * 2,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        fig = plot_rmse_distributions(table)
        FigureCanvasAgg(fig).draw()
    scales = [ax.get_yscale() for ax in fig.axes]
    positive = done == "completed" and rmse_y[0] > 0
    assert scales == ["log" if positive or (done == "completed" and k != 1) else "linear"
                      for k in range(3)]  # fmt: skip


# -- item 3 of the issue: success only when it is -------------------------------------


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def test_an_mp4_is_read_back_and_a_truncated_one_refused(tmp_path) -> None:
    import errno

    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    from quadblf.animation import _write_mp4, check_mp4

    good = tmp_path / "good.mp4"
    _write_mp4(good, iter(_frames(12)), 10, imageio_ffmpeg)
    check_mp4(good, 12, imageio_ffmpeg)
    with pytest.raises(OSError, match="12 of its 13 frames"):
        check_mp4(good, 13, imageio_ffmpeg)
    data = good.read_bytes()
    for cut in (len(data) // 2, len(data) - 8, 100):  # what a full disk leaves
        bad = tmp_path / f"cut{cut}.mp4"
        bad.write_bytes(data[:cut])
        with pytest.raises(OSError) as exc:
            check_mp4(bad, 12, imageio_ffmpeg)
        assert exc.value.errno == errno.EIO and exc.value.filename == str(bad)
        assert "incomplete" in str(exc.value) or "frames" in str(exc.value)


def test_a_gif_is_read_back_and_a_truncated_one_refused(tmp_path) -> None:
    from PIL import Image

    from quadblf.animation import check_gif

    good = tmp_path / "good.gif"
    images = [Image.fromarray(f).quantize(64) for f in _frames(5)]
    images[0].save(good, save_all=True, append_images=images[1:], duration=100, loop=0)
    check_gif(good)
    data = good.read_bytes()
    bad = tmp_path / "bad.gif"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(OSError, match="incomplete") as exc:
        check_gif(bad)
    assert exc.value.filename == str(bad)


# -- item 4 of the issue: plot on a damaged folder validates the manifest first ---------


def valid_manifest() -> dict:
    def entry(key: str, variant: str, controller: str, main: bool) -> dict:
        return {
            "key": key,
            "variant": variant,
            "controller": controller,
            "main": main,
            "group": "paper",
            "note": "",
            "metrics_sha256": "0" * 64,
            "settings": {"simulation": {"duration": 30.0}},
        }

    return {
        "runs": [
            entry("paper/blf", "paper", "blf", True),
            entry("mambo/pid", "mambo", "pid", False),
        ]
    }


def test_check_manifest_accepts_what_run_study_writes() -> None:
    from quadblf.experiments.paper import check_manifest

    check_manifest(valid_manifest(), Path("manifest.json"))


EDITS = [
    ("variant", "marsh"),
    ("variant", None),
    ("controller", "nosuch"),
    ("controller", ["blf"]),
    ("main", "yes"),
    ("key", "../../etc"),
    ("key", "/tmp/x"),
    ("key", 3),
    ("key", "mambo/pid"),  # twice
    ("note", 3),
    ("group", {}),
    ("metrics_sha256", "xyz"),
    ("settings", {"simulation": {"duration": "30"}}),
    ("settings", {"simulation": {"duration": -1.0}}),
    ("settings", []),
]


@pytest.mark.parametrize("field, value", EDITS)
def test_check_manifest_refuses_an_edited_manifest_naming_the_field(field, value) -> None:
    from quadblf.experiments.paper import check_manifest

    m = valid_manifest()
    m["runs"][0][field] = value
    # (a key listed twice is named at its second entry)
    with pytest.raises(ConfigError, match=rf"^manifest\.json: runs\[[01]\]\.{field}") as exc:
        check_manifest(m, Path("manifest.json"))
    one_line(exc.value)


@budget(200)
@given(
    st.integers(0, 1),
    st.sampled_from(
        ["key", "variant", "controller", "main", "group", "note", "metrics_sha256", "settings"]
    ),
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-3, 3),
        st.floats(allow_nan=True),
        st.text(max_size=6),
        st.sampled_from(["paper", "mambo", "blf", "paper/x", "..", "a" * 64]),
        st.lists(st.integers(), max_size=2),
        st.fixed_dictionaries({"simulation": st.fixed_dictionaries({"duration": st.floats()})}),
    ),
)
def test_an_edited_manifest_is_accepted_whole_or_refused_in_one_line(i, field, value) -> None:
    from quadblf.control import registry as reg
    from quadblf.experiments.paper import VARIANTS, check_manifest

    m = valid_manifest()
    m["runs"][i][field] = value
    try:
        check_manifest(m, Path("manifest.json"))
    except ConfigError as exc:
        event("refused")
        one_line(exc)
        assert exc.field in (f"manifest.json: runs[{k}].{field}" for k in (0, 1)) or (
            field == "settings" and exc.field.startswith(f"manifest.json: runs[{i}].settings")
        )
        return
    event("accepted")
    e = m["runs"][i]  # what the figures and tables read, all of the right type
    assert e["variant"] in VARIANTS and e["controller"] in reg.names()
    assert isinstance(e["main"], bool) and ".." not in Path(e["key"]).parts
    assert float(e["settings"]["simulation"]["duration"]) > 0


def test_plot_refuses_an_edited_manifest_before_drawing(tmp_path) -> None:
    import json

    study = tmp_path / "study"
    study.mkdir()
    m = valid_manifest()
    m["runs"][1]["variant"] = "marsh"  # valid JSON; VARIANTS.index crashed on it
    (study / "manifest.json").write_text(json.dumps(m))
    before = tree(study)
    rc, err = run_cli(["plot", str(study)])
    assert rc == 2 and "runs[1].variant = 'marsh'" in one_cli_line(err)
    assert tree(study) == before


# -- item 5: env actions and starts ------------------------------------------------------


@pytest.fixture(scope="module")
def env():
    from quadblf.envs import MamboTrackEnv

    e = MamboTrackEnv(action="thrust_torques")
    e.reset(seed=0)
    return e


BAD_ACTIONS = [
    pytest.param(np.zeros(4) + 0.5j, id="complex"),
    pytest.param(np.zeros((4, 1)), id="shape-4x1"),
    pytest.param(np.zeros((1, 4)), id="shape-1x4"),
    pytest.param("0000", id="string"),
    pytest.param({"a": 0.0}, id="dict"),
    pytest.param([0.0, 0.0, 0.0, "0"], id="a-string-inside"),
    pytest.param(None, id="none"),
    pytest.param(np.zeros(3), id="three"),
]


@pytest.mark.parametrize("action", BAD_ACTIONS)
def test_env_actions_of_the_wrong_type_or_shape_are_refused_naming_the_field(env, action):
    t_before = env._engine.I[0].copy()
    with pytest.raises(ConfigError, match=r"^action = ") as exc:
        env.step(action)
    one_line(exc.value)
    np.testing.assert_array_equal(env._engine.I[0], t_before)  # not stepped


def test_env_steps_real_actions_and_lets_a_non_finite_one_end_the_episode(env) -> None:
    env.reset(seed=1)
    env.step(np.zeros(4, dtype=np.float32))
    env.step([0, 0, 0, 0])  # integers are real numbers
    *_, terminated, _, info = env.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert terminated and info["status"] == "non_finite"  # docs/envs.md, unchanged


def test_vector_env_actions_and_starts_are_checked() -> None:
    from quadblf.envs import MamboTrackVectorEnv
    from quadblf.envs.core import EnvSettings

    venv = MamboTrackVectorEnv(3, action="thrust_torques")
    venv.reset(seed=0)
    for bad in (np.zeros((3, 4)) + 1j, np.zeros((3, 4, 1)), np.zeros((12,)), "x"):
        with pytest.raises(ConfigError, match=r"^actions = "):
            venv.step(bad)
    venv.step(np.zeros((3, 4)))
    for bad in ([0.0] * 11 + ["0.5"], [0.0] * 11 + [1j], [True] * 12, np.zeros((12, 1))):
        with pytest.raises(ConfigError, match=r"^env\.x0"):
            EnvSettings(x0=bad)
    with pytest.raises(ConfigError, match=r"^env\.x0\.z = "):
        EnvSettings(x0={"z": "0.5"})
    with pytest.raises(ConfigError, match=r"^options\.x0 = "):
        from quadblf.envs import MamboTrackEnv

        MamboTrackEnv().reset(seed=0, options={"x0": np.zeros(12) + 0j})


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_animate_on_a_disk_that_fills_exits_1_naming_the_file_and_leaves_none(
    tmp_path, monkeypatch, suffix
) -> None:
    import quadblf.animation as anim

    if suffix == ".mp4":
        pytest.importorskip("imageio_ffmpeg")
    run_dir = tmp_path / "run"
    rc, err = run_cli(["simulate", "--duration", "0.4", "--out", str(run_dir)])
    assert rc == 0, err
    writer = anim._write_mp4 if suffix == ".mp4" else anim._write_gif

    def full_disk(path, *args):  # the writer "succeeds", the file lacks its last bytes
        writer(path, *args)
        data = Path(path).read_bytes()
        Path(path).write_bytes(data[: len(data) - 40])

    monkeypatch.setattr(anim, "_write_mp4" if suffix == ".mp4" else "_write_gif", full_disk)
    out = tmp_path / f"flight{suffix}"
    rc, err = run_cli(["animate", str(run_dir), "--out", str(out), "--fps", "5", "--dpi", "30"])
    line = one_cli_line(err)
    assert rc == 1 and "incomplete" in line and line.endswith(str(out)), err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_an_os_error_naming_a_descriptor_is_still_one_line() -> None:
    import errno

    from quadblf.cli import _os_error_text

    # os.fdopen on a folder's descriptor raised IsADirectoryError(..., 3): the CLI's
    # one-line report of it ended in a TypeError traceback
    text = _os_error_text(IsADirectoryError(errno.EISDIR, "Is a directory", 3))
    assert text == "Is a directory: 3"


# -- sweeps and certify on the work budget (issue 30, item 1) ------------------------


def _sweep_data(runs: int, **sweep) -> dict:
    return {
        "sweep": {"runs": runs, **sweep},
        "controllers": [{"type": "backstepping"}, {"type": "blf"}],
        "scenario": {"duration": 1.0},
    }


def test_a_sweep_table_over_this_machines_memory_is_refused_before_it_runs(monkeypatch):
    from quadblf.sweep import parse_sweep

    monkeypatch.setattr("quadblf.budget.machine_memory", lambda: 1e9)
    # 2 controllers: 1e6 runs make 2e6 rows; at the measured 600 B a row, held twice while
    # the chunks are joined, 2.4e9 B: more than 1e9
    with pytest.raises(ConfigError, match=r"^sweep\.runs = 1000000 .*memory.*2e\+06 rows"):
        parse_sweep(_sweep_data(10**6))
    assert parse_sweep(_sweep_data(10**5)).runs == 10**5  # 2.4e8 B


def test_the_row_estimate_is_no_less_than_a_real_sweep_tables_peak(tmp_path) -> None:
    # the estimate against the memory of a real results table, measured here by pandas
    import pandas as pd

    from quadblf.sweep import parse_sweep, run_sweep
    from quadblf.sweep.spec import RESULT_ROW_BYTES

    data = _sweep_data(4)
    data["scenario"]["duration"] = 0.05
    table = run_sweep(parse_sweep(data), tmp_path / "s", progress=False)
    per_row = pd.DataFrame(table).memory_usage(deep=True).sum() / len(table)
    assert 2 * per_row <= RESULT_ROW_BYTES <= 4 * per_row, per_row


def test_certify_counts_both_bands_against_the_sweep_budget() -> None:
    from quadblf.certify import parse_certify

    # 1001 steps a run, 2 controllers: 100 runs are 2.0e5 steps a band
    data = _sweep_data(100, max_steps=300_000)
    with pytest.raises(ConfigError, match=r"^sweep\.runs = 100 .*x 2 bands x 1001 steps"):
        parse_certify(data)
    assert parse_certify({**data, "certify": {"outside": False}}).sweep.runs == 100


# -- the commands of round two on the command line: any arguments (issue 30, item 7) ---

ROUND_TWO_CERTIFY = """
[sweep]
runs = 2
[[controllers]]
type = "blf"
[scenario]
duration = 0.05
"""


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A real run folder for ``animate`` (0.2 s of flight)."""
    out = tmp_path_factory.mktemp("run") / "run"
    rc, err = run_cli(["simulate", "--duration", "0.2", "--out", str(out)])
    assert rc == 0, err
    return out


round_two_value = st.sampled_from(
    ["0.01", "-1", "nan", "inf", "1e300", "5e-324", "0", "1", "10", "x", "cuda", "cpu", ""]
    + ["blf", "pid", "mpc", "paper", "gif", "--out", "a\nb", "é", "1e-9", "100000"]
) | st.text(max_size=8)
round_two_argv = st.tuples(
    st.sampled_from(["tune", "certify", "animate", "gains", "plot", "reproduce"]),
    st.lists(
        st.tuples(
            st.sampled_from(
                ["--controller", "--budget", "--seed", "--resume", "--backend", "--workers"]
                + ["--scheduler", "--runs", "--fps", "--speed", "--dpi", "--out", "--gains"]
                + ["--certify-runs", "--bounds-draws", "--animations", "--timeseries"]
                + ["--variant", "--duration", "--open"]
            )
            | st.text(max_size=6),
            round_two_value,
        ),
        max_size=4,
    ),
)


class _Reached(Exception):
    """The command got past its checks to its computation."""


def _reached(*args, **kwargs):
    raise _Reached


@budget(150)
@given(round_two_argv)
def test_round_two_commands_exit_2_or_1_with_one_line_or_reach_the_work(run_folder, argv_parts):
    import contextlib
    import tempfile
    from unittest import mock

    import quadblf._compile.warmup
    import quadblf.animation
    import quadblf.certify
    import quadblf.experiments
    import quadblf.tune.run  # noqa: F401 - imported before the patches (see test_fuzz)

    command, pairs = argv_parts
    if any(flag in ("-h", "--help") for flag, _ in pairs):
        return  # help prints many lines and exits 0, as argparse does
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        argv = [command] + [x for pair in pairs for x in pair]
        if command == "tune":
            Path("t.toml").write_text(TUNE_FILE)
            argv.insert(1, "t.toml")
        elif command == "certify":
            Path("c.toml").write_text(ROUND_TWO_CERTIFY)
            argv.insert(1, "c.toml")
        elif command in ("animate",):
            argv.insert(1, str(run_folder))
        before = sorted(os.listdir("."))
        before_run = tree(run_folder)
        with (
            mock.patch("quadblf._compile.warmup.warm_announced", _reached),
            mock.patch("quadblf.tune.run.run_tune", _reached),
            mock.patch("quadblf.certify.certify", _reached),
            mock.patch("quadblf.animation.write_animation", _reached),
            mock.patch("quadblf.experiments.build_outputs", _reached),
            mock.patch("quadblf.experiments.run_study", _reached),
        ):
            try:
                rc, err = run_cli(argv)
            except _Reached:
                event(f"{command}: reached the work")
                return
        event(f"{command}: exit {rc}")
        if command == "gains" and rc == 0:
            return  # gains prints the presets
        assert rc == 2 or (rc == 1 and ("--out" in err or "directory" in err)), (argv, err)
        from tests.test_fuzz import _one_line_error

        _one_line_error(err)  # argparse's own: "quadblf plot: error: ..."
        assert sorted(os.listdir(".")) == before
        assert tree(run_folder) == before_run


@pytest.mark.parametrize("planted", ["inside", "outside", "figures", "series"])
@pytest.mark.parametrize("api", [False, True], ids=["cli", "python"])
def test_certify_refuses_a_link_planted_at_its_folders(tmp_path, planted, api) -> None:
    # a link at OUT/inside took the band's chunks, sweep.json and table outside --out
    from quadblf.certify import certify
    from quadblf.errors import OutputFolderError

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    out = tmp_path / "out"
    out.mkdir()
    (out / planted).symlink_to(elsewhere, target_is_directory=True)
    f = tmp_path / "c.toml"
    f.write_text(ROUND_TWO_CERTIFY)
    before_out, before_elsewhere = tree(out), tree(elsewhere)
    if api:
        with pytest.raises(OutputFolderError, match="symbolic link"):
            certify(f, out)
    else:
        rc, err = run_cli(["certify", str(f), "--out", str(out)])
        assert rc == 1 and "symbolic link" in one_cli_line(err) and planted in err
    assert tree(out) == before_out and tree(elsewhere) == before_elsewhere
