"""Monte Carlo sweeps: determinism across backends, interruption and resume, worker death, bad files."""

import json
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pandas as pd
import pytest

from quadblf.errors import ConfigError
from quadblf.sweep import draw_run, load_sweep, parse_sweep, run_sweep
from quadblf.sweep.run import check_resumable

SWEEP = """
[sweep]
name = "test"
runs = 6
seed = 7
chunk_size = 2
[[controllers]]
type = "backstepping"
[[controllers]]
name = "adaptive_ml"
type = "adaptive"
gain_set = "mambo"
[[controllers]]
type = "blf"
gain_set = "mambo"
[scenario]
duration = 4.0
rotor_saturation = true
[uncertainty]
m = { dist = "uniform", low = -0.3, high = 0.3 }
Iy = { dist = "truncnormal", mean = 0.0, std = 0.1, low = -0.2, high = 0.2 }
[initial_state]
z = { dist = "normal", mean = 0.0, std = 0.05 }
[wind]
mean_speed = { dist = "uniform", low = 0.0, high = 3.0 }
direction = { dist = "uniform", low = 0.0, high = 6.283185307179586 }
turbulence = true
gust_amplitude = { dist = "uniform", low = 0.0, high = 1.0 }
gust_start = 1.0
gust_duration = 1.0
[noise]
phi = 0.002
z = 0.005
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "s.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def reference_table(sweep_file, tmp_path_factory):
    spec = load_sweep(sweep_file)
    return run_sweep(spec, tmp_path_factory.mktemp("ref"), progress=False)


def test_table_shape_and_common_random_numbers(reference_table):
    t = reference_table
    assert len(t) == 6 * 3 and set(t["controller"]) == {"backstepping", "adaptive_ml", "blf"}
    for _, g in t.groupby("run"):
        for col in ("unc_m", "unc_Iy", "x0_z", "wind_seed", "noise_seed"):
            assert g[col].nunique() == 1  # every controller saw the same draws
    assert t["unc_m"].between(-0.3, 0.3).all() and t["unc_Iy"].between(-0.2, 0.2).all()
    assert set(t["status"]) <= {
        "completed",
        "barrier_left",
        "tilt_limit",
        "non_finite",
        "refused_start",
    }
    assert {"rmse_x", "u1_peak", "violations_phi", "peak_ratio_z", "saturation_fraction"} <= set(
        t.columns
    )


def test_draws_depend_on_run_index_only(sweep_file):
    spec = load_sweep(sweep_file)
    assert draw_run(spec, 3) == draw_run(spec, 3)
    assert draw_run(spec, 3) != draw_run(spec, 4)
    other = load_sweep(sweep_file, seed=8)
    assert draw_run(spec, 3)["unc_m"] != draw_run(other, 3)["unc_m"]
    bigger = load_sweep(sweep_file, runs=100)
    assert draw_run(spec, 3) == draw_run(bigger, 3)


def test_chunk_size_does_not_change_the_table(sweep_file, reference_table, tmp_path):
    t = run_sweep(load_sweep(sweep_file), tmp_path, chunk_size=4, progress=False)
    pd.testing.assert_frame_equal(t, reference_table)


def test_local_cluster_gives_the_same_table(sweep_file, reference_table, tmp_path):
    t = run_sweep(load_sweep(sweep_file), tmp_path, scheduler="local", n_workers=2, progress=False)
    pd.testing.assert_frame_equal(t, reference_table)


def test_interrupt_and_resume(sweep_file, reference_table, tmp_path):
    spec = load_sweep(sweep_file)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, stop_after=1, progress=False)
    chunks = list((tmp_path / "chunks").glob("runs-*.parquet"))
    assert len(chunks) == 1 and not list((tmp_path / "chunks").glob(".*tmp"))
    with pytest.raises(ConfigError, match="resume"):
        run_sweep(spec, tmp_path, progress=False)  # refuses to overwrite without --resume
    with pytest.raises(ConfigError, match="resume"):
        run_sweep(load_sweep(sweep_file, seed=99), tmp_path, resume=True, progress=False)
    # a sweep is finished on the backend it started on (cpu and cuda agree to rounding only)
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert meta["backend"] == "cpu"
    with pytest.raises(ConfigError, match="backend = 'cuda'.*'cpu', the backend"):
        check_resumable(spec, tmp_path, resume=True, backend="cuda")
    (tmp_path / "sweep.json").write_text(json.dumps({**meta, "backend": "cuda"}))
    with pytest.raises(ConfigError, match="'cuda', the backend the interrupted sweep"):
        run_sweep(spec, tmp_path, resume=True, progress=False)
    (tmp_path / "sweep.json").write_text(json.dumps(meta))
    t = run_sweep(spec, tmp_path, resume=True, chunk_size=3, progress=False)
    pd.testing.assert_frame_equal(t, reference_table)


def test_killed_worker_has_its_chunk_retried(sweep_file, tmp_path):
    from dask.distributed import Client, LocalCluster

    spec = load_sweep(sweep_file, runs=8)
    expected = run_sweep(spec, tmp_path / "plain", chunk_size=1, progress=False)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with Client(cluster) as client:  # closed before the sweep opens its own client
            pids = list(client.run(os.getpid).values())
        killed = []

        def kill(n_written):
            if n_written == 1 and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        t = run_sweep(
            spec,
            tmp_path / "dask",
            scheduler=cluster.scheduler_address,
            chunk_size=1,
            progress=False,
            on_chunk=kill,
        )
    assert killed
    pd.testing.assert_frame_equal(t, expected)


def test_interrupt_from_a_signal_keeps_finished_chunks(sweep_file, tmp_path):
    # the CLI on a real process: SIGINT while running, exit 130, chunks kept, --resume finishes
    out = tmp_path / "o"
    cmd = [
        sys.executable,
        "-m",
        "quadblf",
        "sweep",
        str(sweep_file),
        "--runs",
        "40",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = threading.Event()

    def watch():
        while proc.poll() is None and not done.is_set():
            if len(list((out / "chunks").glob("runs-*.parquet"))) >= 1:
                proc.send_signal(signal.SIGINT)
                return
            done.wait(0.05)

    threading.Thread(target=watch, daemon=True).start()
    proc.communicate(timeout=300)
    done.set()
    # 20 chunks of 2 runs: the signal lands long before the last one
    assert proc.returncode == 130, proc.stderr
    kept = len(list((out / "chunks").glob("runs-*.parquet")))
    assert 1 <= kept < 20
    rc = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300).returncode
    assert rc == 0
    t = pd.read_parquet(out / "results.parquet")
    assert len(t) == 40 * 3 and np.all(t.groupby("run").size() == 3)
    assert sorted(t["run"].unique()) == list(range(40))


@pytest.mark.parametrize(
    "text, field",
    [
        ('[uncertainty]\nm = { dist = "beta", a = 1.0 }\n', "uncertainty.m.dist"),
        ('[uncertainty]\nm = { dist = "normal", mean = 0.0, std = -0.1 }\n', "uncertainty.m"),
        ("[uncertainty]\nmass = 0.1\n", "uncertainty.mass"),
        ('[uncertainty]\nm = { dist = "uniform", low = -1.5, high = 0.3 }\n', "uncertainty.m"),
        ("[noise]\nphi = -0.01\n", "noise.phi"),
        ("[noise]\nroll = 0.01\n", "noise.roll"),
        ('controllers = ["nosuch"]\n', "controllers[0].type"),
        ('[[controllers]]\ntype = "blf"\ngain_set = "fast"\n', "controllers[0].gain_set"),
        ('[[controllers]]\ntype = "adaptive"\ngamma = 0.0\n', "controller"),
        ("[sweep]\nruns = 0\n", "sweep.runs"),
        ("[sweep]\nworkers = 3\n", "sweep.workers"),
        ('[wind]\nmean_speed = { dist = "uniform", low = -1.0, high = 2.0 }\n', "wind.mean_speed"),
        ('[scenario]\nreference = { type = "spiral" }\n', "reference.type"),
        ("[metrics]\nconstraints = { z = [1.0, 2.0] }\n", "metrics.constraints.z"),
        ("[weather]\nrain = 1\n", "weather"),
    ],
)
def test_bad_sweep_files_give_one_line_errors(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "quadblf", "sweep", str(p), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()


def test_parse_defaults():
    spec = parse_sweep({})
    assert [c.name for c in spec.controllers] == ["backstepping", "adaptive", "blf"]
    assert spec.runs == 100 and spec.settings.duration == 30.0 and not spec.wind.active


SCN = {"duration": 4.0, "reference": {"type": "hover", "position": [0.0, 0.0, 0.0]}}


def test_wind_and_noise_reach_the_runs(tmp_path):
    calm = parse_sweep(
        {"sweep": {"runs": 3, "seed": 1}, "controllers": ["backstepping"], "scenario": SCN}
    )
    windy = parse_sweep(
        {
            "sweep": {"runs": 3, "seed": 1},
            "controllers": ["backstepping"],
            "scenario": SCN,
            "wind": {"mean_speed": 3.0, "turbulence": True},
        }
    )
    noisy = parse_sweep(
        {
            "sweep": {"runs": 3, "seed": 1},
            "controllers": ["backstepping"],
            "scenario": SCN,
            "noise": {"phi": 0.01},
        }
    )
    a = run_sweep(calm, tmp_path / "a", progress=False)
    b = run_sweep(windy, tmp_path / "b", progress=False)
    c = run_sweep(noisy, tmp_path / "c", progress=False)
    # a 3 m/s wind along +x pushes the hovering drone off its x reference; no wind, no x error
    assert np.all(a["rmse_x"] == 0.0)  # calm hover at the start point: no x error at all
    assert np.all(b["rmse_x"] > 1e-3)
    assert b["rmse_x"].nunique() == 3  # each run its own turbulence
    assert np.all(c["rmse_phi"] > a["rmse_phi"]) and c["rmse_phi"].nunique() == 3


def test_tables_are_bit_identical_across_chunk_sizes(sweep_file, reference_table, tmp_path):
    """docs/sweeps.md says "identical": every float equal to the last bit, not within
    assert_frame_equal's default rtol of 1e-5 (issue 18)."""
    t = run_sweep(load_sweep(sweep_file), tmp_path, chunk_size=5, progress=False)
    pd.testing.assert_frame_equal(t, reference_table, check_exact=True)
    num = reference_table.select_dtypes("number").columns
    assert np.array_equal(t[num].to_numpy(), reference_table[num].to_numpy(), equal_nan=True)


def test_gain_set_reads_a_preset_file_as_simulate_gains_does(tmp_path, monkeypatch):
    """A tuned preset file (quadblf tune's output format) in a sweep's gain_set: its gains,
    on top of the preset it names, with single [gains] overriding it; another controller's
    file is refused naming the file."""
    from quadblf.control import BLF_MAMBO_GAINS

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tuned").mkdir()
    (tmp_path / "tuned" / "blf.toml").write_text(
        'controller = "blf"\npreset = "mambo"\n[gains]\nk1 = 123.0\nk12 = 2.75\n'
    )
    text = (
        "[[controllers]]\n"
        'type = "blf"\ngain_set = "tuned/blf.toml"\n'
        "[[controllers]]\n"
        'name = "blf_k2"\ntype = "blf"\ngain_set = "tuned/blf.toml"\ngains = { k2 = 9.0 }\n'
    )
    import tomllib

    spec = parse_sweep(tomllib.loads(text))
    expect = dict(BLF_MAMBO_GAINS.to_dict(), k1=123.0, k12=2.75)  # written out here
    assert spec.controllers[0].controller.gains.to_dict() == expect
    assert spec.controllers[1].controller.gains.to_dict() == dict(expect, k2=9.0)
    (tmp_path / "tuned" / "pid.toml").write_text('controller = "pid"\n[gains]\n')
    with pytest.raises(ConfigError, match="pid.toml"):
        parse_sweep(tomllib.loads('[[controllers]]\ntype = "blf"\ngain_set = "tuned/pid.toml"\n'))
