"""Bad input, interrupted runs, full disks and planted symlinks (issue 16).

Each test breaks one promise of the CLI or the library on purpose and checks
the outcome against what the promise says: a ConfigError naming the field, one
line on stderr with the documented exit status, nothing written, or a result
identical to an undisturbed run.
"""

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadblf import Backstepping, Hover, PlantSettings, SimSettings, simulate
from quadblf.cli import main
from quadblf.config import build_config, read_toml
from quadblf.errors import ConfigError, check_finite, escape, safe_repr
from quadblf.files import check_output_dir, write_figure, write_text_atomic
from quadblf.results.result import load_result

BIG = 10**400  # an integer beyond float range


def _one_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].isprintable(), repr(lines[0])
    return lines[0]


def _errors(err: str) -> str:
    """stderr less the compile notices (progress, not errors: ``quadblf._compile.progress``)."""
    keep = [ln for ln in err.splitlines() if not ln.lstrip(" .").startswith("compil")]
    return "\n".join(keep)


def _files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*")) if d.exists() else []


# -- the validation layer -----------------------------------------------------


@pytest.mark.parametrize("bad", ["30", "0.07", True, False, None, [1.0], {"a": 1}, BIG, np.nan])
def test_check_finite_takes_only_finite_real_numbers(bad):
    with pytest.raises(ConfigError, match="finite real number"):
        check_finite("f", bad)


@pytest.mark.parametrize("good", [3, 3.0, -2.5e-300, np.float64(2.0), np.int32(7)])
def test_check_finite_returns_the_number_as_float(good):
    v = check_finite("f", good)
    assert type(v) is float and v == float(good)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"controller": {"type": ["blf"]}}, "controller.type"),
        ({"reference": {"type": {"a": 1}}}, "reference.type"),
        ({"vehicle": {"m": BIG}}, "vehicle.m"),
        ({"nominal": {"m": -1.0}}, "nominal.m"),
        ({"simulation": {"controller_rate": 5e-324}}, "simulation.controller_rate"),
        ({"simulation": {"controller_rate": 1e-320}}, "simulation.controller_rate"),
        ({"simulation": {"controller_rate": 1e-300}}, "simulation.controller_rate"),
        ({"simulation": {"duration": "30"}}, "simulation.duration"),
        ({"gains": {"k3": "0.07"}}, "gains.k3"),
        ({"vehicle": {"m": "0.07"}}, "vehicle.m"),
        ({"reference": {"type": "circle", "omega": "200"}}, "reference.omega"),
        ({"reference": {"type": "hover", "yaw": [1, 2, 3]}}, "reference.yaw"),
        ({"reference": {"type": "hover", "position": 1.0}}, "reference.position"),
        ({"simulation": {"dt": 1e-9}}, "simulation.duration"),
        ({"simulation": {"duration": 1e300}}, "simulation.duration"),
        ({"initial_state": {"phi": BIG}}, "initial_state.phi"),
        ({"constraints": {"x": "1"}}, "constraints.x"),
        ({"outer_loop": {"filter_omega": "50"}}, "outer_loop.filter_omega"),
        ({"plant": {"noise_std": 5}}, "plant.noise_std"),
        ({"plant": {"noise_std": "000000000000"}}, "plant.noise_std"),
        ({"plant": {"motor_time_constant": BIG}}, "plant.motor_time_constant"),
    ],
)
def test_bad_config_entries_raise_config_error_naming_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        build_config(data)
    assert info.value.field == field
    _one_line(str(info.value))


def test_huge_values_are_elided_in_the_message():
    with pytest.raises(ConfigError) as info:
        build_config({"vehicle": {"m": BIG}})
    assert len(str(info.value)) < 300 and "1329 bits" in str(info.value)


def test_key_names_are_escaped_in_messages():
    key = "k1\nquadblf: error: forged\x1b[2J"
    with pytest.raises(ConfigError) as info:
        build_config({"gains": {key: 1.0}})
    line = _one_line(str(info.value))
    assert "\\n" in line and "\\x1b" in line
    assert escape("über") == "über"  # printable text of any script is kept


def test_safe_repr_survives_deep_nesting():
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    assert safe_repr(deep) == "<list>"


def test_shapes_of_points_and_scalars():
    with pytest.raises(ConfigError, match="three numbers"):
        Hover(position=1.0)
    with pytest.raises(ConfigError, match="reference.yaw"):
        Hover(yaw=[1.0, 2.0, 3.0])
    assert Hover(position=[1, 2, 3]).position == (1.0, 2.0, 3.0)


def test_api_objects_refuse_wrong_types_at_entry():
    with pytest.raises(ConfigError, match="controller_rate"):
        SimSettings(controller_rate="200")
    for kwargs, field in (
        ({"plant": "paper"}, "plant"),
        ({"reference": "paper"}, "reference"),
        ({"vehicle": {"m": 0.07}}, "vehicle"),
        ({"settings": {"dt": 0.001}}, "settings"),
    ):
        with pytest.raises(ConfigError) as info:
            simulate(Backstepping(), **kwargs)
        assert info.value.field == field


def test_a_run_s_steps_are_bounded_by_max_steps():
    assert SimSettings(duration=100.0, max_steps=100_000).n_steps == 100_000
    with pytest.raises(ConfigError, match="max_steps = 1e\\+05"):
        SimSettings(duration=101.0, max_steps=100_000)


def test_simulate_refuses_a_record_too_large_and_says_how_to_fit():
    with pytest.raises(ConfigError, match="needs 6.08e\\+10 B"):
        simulate(Backstepping(), settings=SimSettings(duration=1e5))
    settings = SimSettings(duration=1.0)
    with pytest.raises(ConfigError) as info:
        simulate(Backstepping(), settings=settings, max_record_bytes=1e5)
    keep = int(str(info.value).split("record_every >= ")[1].split()[0])
    # the advice is right: with that record_every the same run fits
    r = simulate(
        Backstepping(),
        settings=SimSettings(duration=1.0, record_every=keep),
        max_record_bytes=1e5,
    )
    assert r.status.value == "completed" and r.t.size == 1000 // keep + 1


@pytest.mark.parametrize(
    "content, expect",
    [
        (b"# caf\xe9\n", "UTF-8"),
        ("[simulation]\nduration = 1.0\n".encode("utf-16"), "UTF-8"),
        (b"[simulation\n", "valid TOML"),
        (("a = " + "[" * 3000 + "]" * 3000 + "\n").encode(), "nested less deeply"),
        (("m = 1" + "0" * 5000 + "\n").encode(), "valid TOML"),
    ],
)
def test_reading_a_bad_toml_file_is_one_config_error(tmp_path, content, expect):
    p = tmp_path / "c.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=expect) as info:
        read_toml(p, field="config")
    _one_line(str(info.value))


def test_nan_counts_of_a_batch_are_missing_not_minus_two_to_the_63():
    from quadblf import Run, simulate_batch
    from quadblf.control.registry import preset_gains

    g = preset_gains(Backstepping, None, {f"k{i}": 1e300 for i in range(1, 13)})
    out = simulate_batch(
        [Run(Backstepping(gains=g)), Run(Backstepping())], settings=SimSettings(duration=0.5)
    )
    df = out.to_dataframe()
    assert df["status"].tolist() == ["non_finite", "completed"]
    for a in ("x", "y", "z", "phi", "theta", "psi"):
        col = df[f"violations_{a}"]
        assert str(col.dtype) == "Int64"
        assert col.isna().tolist() == [True, False] and col.iloc[1] >= 0
    assert df["samples"].tolist() == [0, 501]


# -- checks before writing, one-line failures ------------------------------------


@pytest.mark.parametrize("kind", ["file", "under_file", "long_name", "devnull"])
def test_unusable_out_is_refused_before_computing(tmp_path, capsys, kind):
    f = tmp_path / "f"
    f.write_text("keep")
    out = {
        "file": f,
        "under_file": f / "sub",
        "long_name": tmp_path / ("x" * 300),
        "devnull": Path(os.devnull),
    }[kind]
    before = _files(tmp_path)
    # a bad folder is exit status 1, as a full disk or a refused permission (issue 16)
    assert main(["simulate", "--duration", "0.01", "--out", str(out)]) == 1
    assert "--out" in _one_line(capsys.readouterr().err)
    assert _files(tmp_path) == before and f.read_text() == "keep"


def test_check_output_dir_accepts_new_and_existing_folders(tmp_path):
    assert check_output_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert not (tmp_path / "a").exists()  # nothing created
    assert check_output_dir(tmp_path) == tmp_path


SMALL_SWEEP = """
[sweep]
runs = 4
seed = {seed}
chunk_size = 2
[[controllers]]
type = "backstepping"
[scenario]
duration = 0.2
[uncertainty]
m = {{ dist = "uniform", low = -0.2, high = 0.2 }}
"""


@pytest.fixture()
def small_sweep(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SMALL_SWEEP.format(seed=1))
    return p


@pytest.mark.parametrize(
    "scheduler, reason",
    [("tcp://127.0.0.1:1", "reachable"), ("garbage://x", "tcp://host:port"), ("tcp://h", "tcp")],
)
def test_sweep_refuses_a_bad_scheduler_before_writing(
    small_sweep, tmp_path, capsys, scheduler, reason
):
    out = tmp_path / "out"
    assert main(["sweep", str(small_sweep), "--scheduler", scheduler, "--out", str(out)]) == 2
    assert reason in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_sweep_refuses_unbounded_work_before_writing(small_sweep, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(small_sweep), "--runs", str(10**12), "--out", str(out)]) == 2
    assert "split the sweep" in _one_line(capsys.readouterr().err)
    p = tmp_path / "long.toml"
    p.write_text(SMALL_SWEEP.format(seed=1).replace("duration = 0.2", "duration = 1e6"))
    assert main(["sweep", str(p), "--out", str(out)]) == 2
    assert "max_steps" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_ctrl_c_is_exit_130_and_one_line(tmp_path, capsys, monkeypatch):
    import quadblf.sim.single

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(quadblf.sim.single, "simulate", interrupted)
    out = tmp_path / "o"
    assert main(["simulate", "--duration", "0.01", "--out", str(out)]) == 130
    # the compile notices, where this test is the first to need the kernels, are progress
    assert _one_line(_errors(capsys.readouterr().err)) == "quadblf: interrupted"
    assert not out.exists()


def test_a_full_disk_is_exit_1_naming_the_file_and_leaves_no_temporary(
    tmp_path, capsys, monkeypatch
):
    import quadblf.files

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(quadblf.files.os, "fsync", no_space)
    out = tmp_path / "o"
    assert main(["simulate", "--duration", "0.01", "--out", str(out)]) == 1
    line = _one_line(_errors(capsys.readouterr().err))
    assert "No space left on device" in line and str(out / "timeseries.csv") in line
    assert _files(out) == []  # the temporary file is gone


def test_a_real_full_disk_on_a_small_tmpfs(tmp_path, capsys):
    mnt = tmp_path / "full"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        # root can mount one on the project's machines (CI included): there it must run
        assert os.geteuid() != 0, f"root could not mount a tmpfs: {r.stderr!r}"
        pytest.skip("cannot mount a tmpfs without root (the injected ENOSPC test still runs)")
    try:
        assert main(["simulate", "--duration", "1", "--out", str(mnt / "o")]) == 1
        assert "No space left on device" in _one_line(_errors(capsys.readouterr().err))
        assert _files(mnt) == ["o"]
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_a_closed_pipe_is_quiet(tmp_path):
    # the reader is gone before quadblf writes its first line (as for `| head -0`):
    # every write to stdout fails with EPIPE, deterministically
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    cmd = [sys.executable, "-m", "quadblf", "simulate", "--duration", "0.5", "--out", str(tmp_path)]
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run(cmd, stdout=w, stderr=subprocess.PIPE, env=env, timeout=300)
    finally:
        os.close(w)
    err = [ln for ln in p.stderr.decode().splitlines() if "compil" not in ln]
    assert p.returncode == 141 and err == []


# -- atomic outputs ---------------------------------------------------------------


def test_a_planted_symlink_is_replaced_not_followed(tmp_path, capsys):
    outside = tmp_path / "outside.txt"
    outside.write_text("precious")
    out = tmp_path / "o"
    out.mkdir()
    (out / "timeseries.csv").symlink_to(outside)
    (out / "metrics.json").symlink_to(outside)
    assert main(["simulate", "--duration", "0.05", "--out", str(out)]) == 0
    assert outside.read_text() == "precious"
    assert not (out / "timeseries.csv").is_symlink() and load_result(out).t.size == 51
    import matplotlib.pyplot as plt

    fig = plt.figure()
    (out / "f.svg").symlink_to(outside)
    write_figure(fig, out / "f.svg")
    plt.close(fig)
    assert outside.read_text() == "precious" and "</svg>" in (out / "f.svg").read_text()


def test_files_of_two_runs_are_not_taken_for_one(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    simulate(Backstepping(), settings=SimSettings(duration=0.05)).save(a)
    simulate(Backstepping(), settings=SimSettings(duration=0.06)).save(b)
    assert load_result(a).t.size == 51
    shutil.copy(b / "timeseries.csv", a / "timeseries.csv")  # as if killed between the two
    with pytest.raises(ConfigError, match="written with"):
        load_result(a)


def test_write_text_atomic_leaves_nothing_on_failure(tmp_path, monkeypatch):
    import quadblf.files

    def fail(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(quadblf.files.os, "replace", fail)
    with pytest.raises(KeyboardInterrupt):
        write_text_atomic(tmp_path / "x.txt", "data")
    assert _files(tmp_path) == []


# -- resume that repairs ------------------------------------------------------------


def _damage(chunks: Path, how: str, foreign: Path) -> Path:
    files = sorted(chunks.glob("runs-*.parquet"))
    f = files[0]
    data = f.read_bytes()
    if how == "truncated":
        f.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        f.write_bytes(b"")
    elif how == "random":
        f.write_bytes(np.random.default_rng(0).bytes(len(data)))
    elif how == "foreign":  # a chunk of a sweep with another seed, same name
        shutil.copy(foreign, f)
    elif how == "renamed_copy":  # the same chunk under another run range's name
        f = chunks / "runs-0000002-0000003.parquet"
        shutil.copy(files[0], f)
    elif how == "rows_missing":
        import pyarrow.parquet as pq

        t = pq.read_table(f)
        pq.write_table(t.slice(0, 1), f)
    elif how == "value_changed":  # a bit flip that still decodes: only the digest sees it
        import pyarrow as pa
        import pyarrow.parquet as pq

        t = pq.read_table(f)
        i = t.schema.get_field_index("rmse_z")
        col = t.column(i).to_numpy().copy()
        col[0] = np.nextafter(col[0], np.inf)
        pq.write_table(t.set_column(i, t.field(i), pa.array(col)), f)
    return f


@pytest.mark.parametrize(
    "how",
    ["truncated", "empty", "random", "foreign", "renamed_copy", "rows_missing", "value_changed"],
)
def test_resume_sets_a_damaged_chunk_aside_and_gives_the_uninterrupted_table(
    small_sweep, tmp_path, how
):
    from quadblf.sweep import load_sweep, run_sweep

    spec = load_sweep(small_sweep)
    reference = run_sweep(spec, tmp_path / "ref", progress=False)
    other = tmp_path / "o.toml"
    other.write_text(SMALL_SWEEP.format(seed=2))
    run_sweep(load_sweep(other), tmp_path / "other", progress=False)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, stop_after=1, progress=False)
    (out / "chunks" / ".runs-0000000-0000001.parquet.x.tmp").write_bytes(b"left over")
    damaged = _damage(
        out / "chunks", how, tmp_path / "other" / "chunks" / "runs-0000000-0000001.parquet"
    )
    table = run_sweep(spec, out, resume=True, progress=False)
    pd.testing.assert_frame_equal(table, reference)
    assert damaged.with_name(damaged.name + ".damaged").exists()
    assert not list((out / "chunks").glob(".*tmp"))


def test_resume_names_the_damaged_chunk_in_one_line(small_sweep, tmp_path, capsys):
    out = tmp_path / "out"
    from quadblf.sweep import load_sweep, run_sweep

    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_sweep(small_sweep), out, stop_after=1, progress=False)
    (out / "chunks" / "runs-0000000-0000001.parquet").write_bytes(b"garbage")
    assert main(["sweep", str(small_sweep), "--out", str(out), "--resume"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "unusable" in ln]
    assert len(err) == 1 and "runs-0000000-0000001.parquet" in err[0]


@pytest.mark.parametrize("content", ["{not json", "[1, 2]", ""])
def test_a_broken_sweep_json_is_refused_in_one_line(small_sweep, tmp_path, capsys, content):
    from quadblf.sweep import load_sweep, run_sweep

    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_sweep(small_sweep), out, stop_after=1, progress=False)
    (out / "sweep.json").write_text(content)
    before = _files(out)
    assert main(["sweep", str(small_sweep), "--out", str(out), "--resume"]) == 2
    assert "resume" in _one_line(capsys.readouterr().err)
    assert _files(out) == before


def test_chunks_as_a_file_is_refused(small_sweep, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "chunks").write_text("")
    assert main(["sweep", str(small_sweep), "--out", str(out)]) == 2
    assert "chunks" in _one_line(capsys.readouterr().err)


# -- the numba cache ------------------------------------------------------------------


def test_no_writable_cache_folder_is_a_warning_not_an_import_error(tmp_path):
    (tmp_path / "nolocator.py").write_text(
        "class NoLocator:\n    @classmethod\n    def from_function(cls, f, p):\n        return None\n"
    )
    src = Path(__file__).parents[1] / "src"
    env = {
        **os.environ,
        "PYTHONPATH": f"{tmp_path}{os.pathsep}{src}",
        "NUMBA_CACHE_LOCATOR_CLASSES": "nolocator.NoLocator",
    }
    code = "import quadblf._compile.jit as j; print(j.CACHE)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False" and "cannot cache" in r.stderr


def test_refresh_skips_a_cache_folder_it_may_not_read(tmp_path, monkeypatch):
    from quadblf._compile.jit import refresh_kernel_cache

    def denied(self):
        raise PermissionError(errno.EACCES, "Permission denied", str(self))

    monkeypatch.setattr(Path, "is_dir", denied)
    assert refresh_kernel_cache([tmp_path / "x"], "abc") == 0


def test_metrics_json_names_the_timeseries_digest(tmp_path):
    import hashlib

    simulate(Backstepping(), plant=PlantSettings(), settings=SimSettings(duration=0.05)).save(
        tmp_path
    )
    meta = json.loads((tmp_path / "metrics.json").read_text())
    digest = hashlib.sha256((tmp_path / "timeseries.csv").read_bytes()).hexdigest()
    assert meta["files"]["timeseries.csv"]["sha256"] == digest


# -- reproduce: the previous complete study, or the new one, never a mix --------------


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture()
def short_study(tmp_path):
    from quadblf.experiments import run_study, study_runs

    out = tmp_path / "study"
    run_study(study_runs(("paper",), duration=0.3), out)
    return out


def test_an_interrupted_simulation_leaves_the_previous_study(short_study, monkeypatch):
    import quadblf.experiments.paper as paper
    from quadblf.experiments import load_study, run_study, study_runs

    before = _tree(short_study)
    calls = []
    real = paper.simulate

    def interrupt_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(paper, "simulate", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        run_study(study_runs(("paper",), duration=0.4), short_study)
    assert _tree(short_study) == before
    load_study(short_study)  # still complete


def test_a_study_interrupted_while_writing_is_refused_by_plot(short_study, monkeypatch, capsys):
    import quadblf.sim.single
    from quadblf.experiments import load_study, run_study, study_runs

    saves = []
    real = quadblf.results.result.SimResult.save

    def interrupt_second(self, *args, **kwargs):
        saves.append(1)
        if len(saves) == 2:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(quadblf.results.result.SimResult, "save", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        run_study(study_runs(("paper",), duration=0.4), short_study)
    monkeypatch.undo()
    with pytest.raises(ConfigError, match="interrupted while writing"):
        load_study(short_study)  # one new run beside old ones, and the old manifest
    assert main(["plot", str(short_study)]) == 2
    assert "reproduce again" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("content", ["{", "[]", '{"runs": 5}', '{"runs": [{"x": 1}]}'])
def test_plot_refuses_a_broken_manifest_in_one_line(short_study, capsys, content):
    (short_study / "manifest.json").write_text(content)
    assert main(["plot", str(short_study)]) == 2
    assert "manifest.json" in _one_line(capsys.readouterr().err)


def test_turbulence_at_a_vanishing_mean_wind_is_the_still_air_limit():
    # found by the sweep-grammar fuzzing: mean_speed = 3.5e-288 with turbulence was a
    # LinAlgError; the Dryden intensity is a tenth of the mean speed, so the limit is no gust
    from quadblf.model.disturbances import MIN_TURBULENCE_SPEED, wind_series

    for v in (3.5e-288, 1e-15, MIN_TURBULENCE_SPEED / 2):
        w = wind_series(1.0, mean_speed=v, turbulence=True, seed=1)
        np.testing.assert_array_equal(w, wind_series(1.0, mean_speed=v, seed=1))
    w = wind_series(1.0, mean_speed=MIN_TURBULENCE_SPEED, turbulence=True, seed=1)
    still = wind_series(1.0, mean_speed=MIN_TURBULENCE_SPEED, seed=1)
    assert 0 < np.abs(w - still).max() < 1e-5  # turbulence of a 1e-6 m/s wind: tiny, present


def test_a_run_too_large_is_one_line_from_the_cli_before_any_compile_notice(tmp_path, capsys):
    out = tmp_path / "o"
    assert (
        main(["simulate", "--controller", "adaptive", "--duration", "1e5", "--out", str(out)]) == 2
    )
    assert "record_every >= " in _one_line(capsys.readouterr().err)
    assert not out.exists()
