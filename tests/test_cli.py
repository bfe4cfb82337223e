"""The CLI end to end, in temporary folders."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from quadblf.cli import main

REQUIRED = "t,x,y,z,phi,theta,psi,x_d,y_d,z_d,phi_d,theta_d,psi_d,U1,U2,U3,U4".split(",")


def test_simulate_writes_timeseries_and_metrics(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "simulate",
            "--controller",
            "backstepping",
            "--trajectory",
            "paper",
            "--duration",
            "6",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    df = pd.read_csv(out / "timeseries.csv")
    assert list(df.columns[: len(REQUIRED)]) == REQUIRED
    assert len(df) == 6001 and df["t"].iloc[-1] == pytest.approx(6.0)
    assert np.all(np.isfinite(df[REQUIRED].to_numpy()))
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "completed"
    assert set(m["rmse"]) == {"x", "y", "z", "phi", "theta", "psi"}
    assert m["u1_peak"] >= m["u1_final"] > 0
    # the metrics file agrees with the time series it sits beside
    assert m["rmse"]["z"] == pytest.approx(np.sqrt(np.mean((df["z_d"] - df["z"]) ** 2)), rel=1e-6)
    assert m["settings"]["controller"]["controller"] == "backstepping"
    text = capsys.readouterr().out
    assert "rmse" in text and "completed" in text


def test_config_file_sets_gains_reference_and_dt(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        '[gains]\nk7 = 3.0\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 0.5]\n'
        "[simulation]\ndt = 0.002\nduration = 2.0\n[plant]\nrotor_saturation = true\n"
        "[initial_state]\nz = 0.2\n"
    )
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(cfg), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["settings"]["controller"]["gains"]["k7"] == 3.0
    assert m["settings"]["simulation"]["dt"] == 0.002
    assert m["settings"]["plant"]["rotor_saturation"] is True
    df = pd.read_csv(out / "timeseries.csv")
    assert len(df) == 1001 and df["z"].iloc[0] == pytest.approx(0.2) and df["z_d"].iloc[0] == 0.5


@pytest.mark.parametrize(
    "toml, field",
    [
        ("[gains]\nk13 = 1.0\n", "gains.k13"),
        ("[gains]\nk1 = -5.0\n", "gains.k1"),
        ("[vehicle]\nm = 0.0\n", "vehicle.m"),
        ("[vehicle]\nmass = 1.0\n", "vehicle.mass"),
        ("[simulation]\ndt = -0.001\n", "simulation.dt"),
        ('[reference]\ntype = "spiral"\n', "reference.type"),
        ('[plant]\nmodel = "exact"\n', "plant.model"),
        ("[wind]\nspeed = 3.0\n", "wind"),
        ("[initial_state]\nq = 1.0\n", "initial_state.q"),
        ("[outer_loop]\nmax_tilt = 2.0\n", "outer_loop.max_tilt"),
        ('[controller]\ntype = "nosuch"\n', "controller.type"),
        ("[controller]\ngamma = 1.0\n", "controller.gamma"),
        ("gains = 3\n", "gains"),
        ("[gains\n", "config"),
    ],
)
def test_bad_config_one_line_error_exit_2_nothing_written(tmp_path, toml, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "quadblf", "simulate", "--config", str(cfg), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert not out.exists()


def test_missing_config_and_bad_choice(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "quadblf", "simulate", "--config", str(tmp_path / "no.toml")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run(
        [sys.executable, "-m", "quadblf", "simulate", "--controller", "nosuch"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_console_script_installed():
    from pathlib import Path

    script = Path(sys.executable).parent / "quadblf"  # installed beside the interpreter
    proc = subprocess.run([str(script), "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "simulate" in proc.stdout


def test_adaptive_from_cli_with_settings(tmp_path):
    cfg = tmp_path / "a.toml"
    cfg.write_text(
        '[controller]\ntype = "adaptive"\ngamma = 0.1\nb_interval = [0.5, 2.0]\n[controller.gammas]\nb_z = 0.2\n'
        "[gains]\nk1 = 55.0\nk2 = 45.0\nk3 = 52.0\nk4 = 47.0\nk5 = 2.0\nk6 = 1.9\nk9 = 2.8\nk10 = 1.3\n"
        "k11 = 2.5\nk12 = 2.5\n[nominal]\nm = 0.05\n"
    )
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(cfg), "--duration", "3", "--out", str(out)]) == 0
    df = pd.read_csv(out / "timeseries.csv")
    for name in ("a1", "a3", "b1", "a4", "a6", "b2", "a7", "b3", "b_z", "b_x", "b_y"):
        assert f"{name}_hat" in df.columns
    assert df["b_z_hat"].iloc[0] == pytest.approx(1 / 0.05)
    assert df["b_z_hat"].iloc[-1] != df["b_z_hat"].iloc[0]
    m = json.loads((out / "metrics.json").read_text())
    assert m["settings"]["controller"]["gamma"] == 0.1
    assert m["settings"]["controller"]["nominal"]["m"] == 0.05
    bad = tmp_path / "b.toml"
    bad.write_text('[controller]\ntype = "adaptive"\ngamma = -1.0\n')
    assert main(["simulate", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2


def test_blf_metrics_carry_constraints_and_prop1(tmp_path):
    out = tmp_path / "blf"
    assert main(["simulate", "--controller", "blf", "--duration", "5", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for axis in ("x", "y", "z", "phi", "theta", "psi"):
        v = m["constraint_violations"][axis]
        assert set(v) >= {"count", "time_outside", "peak_ratio"}
        assert m["prop1_bound"][axis]["holds"] is True
    df = pd.read_csv(out / "timeseries.csv")
    for name in ("V1", "V2", "margin_phi", "margin_y"):
        assert name in df.columns


def test_constraints_table_applies_to_blf_and_to_the_evaluation(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller]\ntype = "backstepping"\n[constraints]\nx = 0.1\ny = [-0.5, 0.5]\n')
    out = tmp_path / "o"
    assert main(["simulate", "--config", str(cfg), "--duration", "6", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["constraints"]["x"] == 0.1
    assert m["constraint_violations"]["x"]["count"] == 1
    assert "prop1_bound" not in m
    cfg.write_text('[controller]\ntype = "blf"\n[constraints]\nz = [-1.5, 0.5]\n')
    assert main(["simulate", "--config", str(cfg), "--duration", "2", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["settings"]["controller"]["constraints"]["z"] == [-1.5, 0.5]
    assert m["prop1_bound"]["z"]["bound"][0] < 0
    cfg.write_text("[constraints]\nz = [1.0, 2.0]\n")
    assert main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists()


def test_a_run_that_ends_early_exits_3_after_writing_its_files(tmp_path, capsys):
    """The paper's adaptive gains from the origin onto the circle hit the tilt limit: exit
    status 3, files written, and the summary says the RMSE covers less than asked for."""
    from quadblf.cli import EXIT_RUN_FAILED

    out = tmp_path / "adaptive"
    argv = ["simulate", "--controller", "adaptive", "--gains", "paper", "--trajectory", "circle"]
    argv += ["--start", "origin", "--duration", "6", "--timeseries", "none", "--out", str(out)]
    rc = main(argv)
    assert rc == EXIT_RUN_FAILED == 3
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "tilt_limit" and m["t_end"] < 6.0
    w = m["rmse_window"]
    assert w["short"] is True and w["to"] == pytest.approx(m["t_end"]) and w["asked"] == 6.0
    text = capsys.readouterr().out
    assert "of the 6 s asked for: the run ended early" in text
    # a run that completes exits 0 and says nothing of the window
    rc = main(
        ["simulate", "--duration", "2", "--timeseries", "none", "--out", str(tmp_path / "ok")]
    )
    m = json.loads((tmp_path / "ok" / "metrics.json").read_text())
    assert rc == 0 and m["rmse_window"] == {"from": 0.0, "to": 2.0, "asked": 2.0, "short": False}
    assert "ended early" not in capsys.readouterr().out


def test_a_gains_file_names_the_controller_unless_one_is_given(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('controller = "blf"\npreset = "mambo"\n[gains]\nk1 = 30.0\n')
    out = tmp_path / "o"
    rc = main(["simulate", "--gains", str(f), "--duration", "1", "--timeseries", "none",
               "--out", str(out)])  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert rc == 0 and m["settings"]["controller"]["controller"] == "blf"
    assert m["settings"]["controller"]["gains"]["k1"] == 30.0
    # another controller given: refused in one line, nothing written
    capsys.readouterr()
    rc = main(["simulate", "--controller", "pid", "--gains", str(f), "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "controller" in err
    assert not (tmp_path / "p").exists()
