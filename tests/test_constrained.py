"""The registered host controllers mpc and cbf: settings at the boundary, the CLI, and the
study's section "Keeping inside the bounds" measured independently."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadblf import simulate
from quadblf.control import CBF, MPC, PID, Backstepping, registry
from quadblf.control.cbf import CBFSettings
from quadblf.control.mpc import MPCSettings
from quadblf.errors import ConfigError
from quadblf.model.constraints import PAPER_CONSTRAINTS
from quadblf.model.dynamics import PlantSettings
from quadblf.sim.settings import SimSettings


def test_mpc_and_cbf_are_registered_host_controllers() -> None:
    assert registry.names("host") == ("mpc", "cbf")
    assert "mpc" not in registry.names("compiled")
    assert set(registry.names()) == set(registry.names("compiled")) | {"mpc", "cbf"}
    with pytest.raises(ConfigError, match="runs_on"):
        registry.names("gpu")


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: MPC(settings={"horizon": 10}), "settings"),
        (lambda: MPC(gains="fast"), "gains"),
        (lambda: MPC(inner=Backstepping()), "inner"),
        (lambda: MPC(rate=0.0), "rate"),
        (lambda: CBF(inner=None), "inner"),
        (lambda: CBF(inner=MPC()), "inner"),
        (lambda: CBF(settings=CBFSettings(axes=("q",))), "cbf.axes"),
        (lambda: MPC(settings=MPCSettings(horizon=1)), "mpc.horizon"),
        (lambda: CBF(constraints={"phi": 0.3}), "constraints"),
    ],
)
def test_bad_settings_in_python_name_the_field(make, field) -> None:
    with pytest.raises(ConfigError) as info:
        make()
    assert info.value.field == field


BAD_CONFIGS = {
    "horizon": ('type = "mpc"\nhorizon = 2', "controller.horizon"),
    "unknown key": ('type = "mpc"\nhorizont = 20', "controller.horizont"),
    "ipopt option": ('type = "mpc"\nipopt_options = { tol = "x" }', None),
    "rate": ('type = "mpc"\nrate = 300', "controller.rate"),
    "negative rate": ('type = "cbf"\nrate = -5', "controller.rate"),
    "inner host": ('type = "cbf"\ninner = "mpc"', "controller.inner"),
    "inner preset": ('type = "cbf"\ninner_preset = "nope"', "controller.inner_preset"),
    "slack": ('type = "cbf"\nslack_penalty = -1', "controller.slack_penalty"),
    "axes": ('type = "cbf"\naxes = ["phi", "phi"]', "controller.axes"),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGS))
def test_bad_mpc_and_cbf_settings_give_one_line_and_exit_2(case, tmp_path: Path) -> None:
    table, field = BAD_CONFIGS[case]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[controller]\n{table}\n")
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "quadblf", "simulate", "--config", str(cfg), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("quadblf: error")]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    if field is not None:
        assert lines[0].startswith(f"quadblf: error: {field} ="), lines[0]
    assert not out.exists()


def _margin_by_hand(result) -> tuple[float, str]:
    """The largest |e|/bound of a run, from its record: e = actual - desired, with the
    desired roll and pitch the controller's (diagnostics) and the rest the reference."""
    e = {
        "phi": result.state("phi") - result.diagnostics["phi_d"],
        "theta": result.state("theta") - result.diagnostics["theta_d"],
        "psi": result.state("psi") - result.ref("psi_d"),
        "z": result.state("z") - result.ref("z_d"),
        "x": result.state("x") - result.ref("x_d"),
        "y": result.state("y") - result.ref("y_d"),
    }
    bounds = PAPER_CONSTRAINTS.bounds()
    ratios = {}
    for i, (a, err) in enumerate(e.items()):
        lo, hi = bounds[i]
        ratios[a] = float(np.max(np.where(err >= 0, err / hi, err / lo)))
    worst = max(ratios, key=lambda a: ratios[a])
    return ratios[worst], worst


@pytest.mark.parametrize("method", ["cbf (pid)", "mpc"])
def test_a_row_of_the_section_is_its_run_measured_by_hand(method) -> None:
    from quadblf.experiments.bounds_study import _fly

    row = _fly(("mambo", "nominal", method, None), 4.0)
    ctrl = CBF(inner=PID()) if method == "cbf (pid)" else MPC()
    result = simulate(
        ctrl, plant=PlantSettings(rotor_saturation=True), settings=SimSettings(duration=4.0)
    )
    margin, axis = _margin_by_hand(result)
    assert row["margin"] == pytest.approx(margin, rel=1e-12) and row["margin_axis"] == axis
    assert (row["violations"] > 0) == (margin >= 1.0)
    # compute per call: the same number of calls at the controller's period; times differ
    period = 1.0 / ctrl.rate
    assert row["period_ms"] == pytest.approx(1e3 * period)
    assert result.host["call_s"].size == round(4.0 / period) + 1
    assert 0 < row["median_ms"] <= row["p99_ms"]
    x_rmse = math.sqrt(np.mean((result.state("x") - result.ref("x_d")) ** 2))
    assert row["rmse_x"] == pytest.approx(x_rmse, rel=1e-9)


def test_the_pid_desired_roll_jumps_past_the_bound_at_the_step() -> None:
    """Why a filter over PID cannot keep the roll bound at t = 3 s (docs/constraints.md):
    its desired roll (no command filter) jumps by more than the bound, so the error does
    while the vehicle has not moved; backstepping's filtered desired roll does not jump."""
    s = SimSettings(duration=3.2)
    pid = simulate(CBF(inner=PID()), settings=s)
    i = int(np.searchsorted(pid.t, 3.0))
    jump = abs(pid.diagnostics["phi_d"][i] - pid.diagnostics["phi_d"][i - 1])
    assert jump > PAPER_CONSTRAINTS.phi
    assert abs(pid.state("phi")[i] - pid.state("phi")[i - 1]) < 1e-3
    bs = simulate(CBF(inner=Backstepping()), settings=s)
    assert abs(np.diff(bs.diagnostics["phi_d"][i - 5 : i + 5])).max() < 0.05


@pytest.mark.parametrize("name", ["mpc", "cbf"])
def test_python_and_the_cli_fly_the_same_host_run(name, tmp_path: Path, capsys) -> None:
    """The class with no arguments and ``quadblf simulate --controller NAME`` with no
    options give the same run (every metric but the machine's compute times)."""
    import json

    from quadblf.cli import main

    settings = SimSettings(duration=2.0)
    py = simulate(registry.get(name)(), settings=settings).metrics()
    out = tmp_path / name
    argv = ["simulate", "--controller", name, "--duration", "2", "--timeseries", "none"]
    assert main([*argv, "--out", str(out)]) == 0
    cli = json.loads((out / "metrics.json").read_text())
    for key in ("rmse", "max_abs_error", "control_effort", "constraint_violations", "t_end"):
        assert json.loads(json.dumps(py[key])) == cli[key], key
    for key in ("calls", "period_s"):  # not the times, nor the calls over the period
        assert py["compute"][key] == cli["compute"][key]
    counters = {k: v for k, v in py["compute"]["stats"].items() if "time" not in k}
    assert counters == {k: cli["compute"]["stats"][k] for k in counters}


def test_the_environments_refuse_a_host_controller_naming_the_field() -> None:
    """The environments step compiled laws only (sweeps, certify and tune take host
    controllers: tests/test_host_sweeps.py)."""
    from quadblf.envs.core import EnvSettings

    with pytest.raises(ConfigError) as info:
        EnvSettings(controller=MPC(), action="residual")
    assert info.value.field == "env.controller"


def test_the_margins_figure_draws_margins_csv_and_is_kept_while_unchanged(
    tmp_path, monkeypatch
) -> None:
    """Each line is a (case, method) series of margins.csv as written, with the bound at 1;
    the figure is drawn again only when a margins.csv or one of its files changed."""
    import pandas as pd

    from quadblf.experiments import bounds_study as bs

    t = np.arange(0.0, 6.0, 0.02)
    pairs = [("nominal", "mpc"), ("nominal", "cbf (pid)"), ("tuned", "mpc")]
    df = pd.concat(
        [
            pd.DataFrame(
                {"case": c, "method": m, "t": t, "ratio": (k + 1) * 0.3 * np.abs(np.sin(t))}
            )
            for k, (c, m) in enumerate(pairs)
        ],
        ignore_index=True,
    )
    folder = tmp_path / "bounds" / "mambo"
    folder.mkdir(parents=True)
    df.to_csv(folder / "margins.csv", index=False)
    fig = bs._margins_plot({"mambo": (folder / "margins.csv").read_bytes()})
    ax, zoom = fig.axes[:2]
    lines = {ln.get_label(): ln for ln in ax.lines if not ln.get_label().startswith("_")}
    assert set(lines) == {"mpc", "cbf (pid)", "mpc (tuned)"}
    for k, (c, m) in enumerate(pairs):
        label = m + (" (tuned)" if c == "tuned" else "")
        np.testing.assert_allclose(lines[label].get_xdata(), t, rtol=1e-15)
        np.testing.assert_allclose(
            lines[label].get_ydata(), (k + 1) * 0.3 * np.abs(np.sin(t)), rtol=1e-15
        )
    assert (
        lines["mpc (tuned)"].get_linestyle() == ":" and lines["cbf (pid)"].get_linestyle() == "--"
    )
    assert any(np.all(np.asarray(ln.get_ydata()) == 1.0) for ln in ax.lines)  # the bound
    assert zoom.get_xlim() == bs.MARGINS_ZOOM

    drawn = []
    real = bs._margins_plot
    monkeypatch.setattr(bs, "_margins_plot", lambda found: drawn.append(1) or real(found))
    first = bs.margins_figure(tmp_path)
    assert bs.margins_figure(tmp_path) == first and drawn == [1]  # kept
    df.loc[3, "ratio"] = 1.7
    df.to_csv(folder / "margins.csv", index=False)
    assert bs.margins_figure(tmp_path) != first and drawn == [1, 1]  # the data changed
    (tmp_path / "bounds" / "figures" / "margins.png").write_bytes(b"edited")
    bs.margins_figure(tmp_path)
    assert drawn == [1, 1, 1]  # a file of it was edited
    assert bs.margins_figure(tmp_path / "elsewhere") is None
