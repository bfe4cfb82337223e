"""quadblf tune: reproducibility across backends and resuming, the constraint ranking,
the objective against simulate() time series, and bad tune files."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadblf.cli import main
from quadblf.config import load_preset_file
from quadblf.control import BLF, BLF_MAMBO_GAINS
from quadblf.model.dynamics import PlantSettings
from quadblf.model.parameters import MAMBO
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate
from quadblf.sweep.run import draw_run
from quadblf.tune import Evaluator, parse_tune, run_tune
from quadblf.tune.objective import candidate_value, score_runs

SMALL = """
[tune]
name = "small"
controllers = ["blf"]
optimizer = "{optimizer}"
budget = 15
population = 5
seed = 3
runs = 2

[controllers.blf]
start = "mambo"
tune = ["k1", "k2", "k7", "k8"]
range = 4.0

[objective]
rmse = {{ x = 1.0, y = 1.0, z = 2.0, phi = 0.01 }}
effort = 0.01
saturation = 0.5

[scenario]
references = [{{ type = "paper" }}]
duration = 2.0
dt = 0.001
controller_rate = 200.0
rotor_saturation = true

[uncertainty]
m = {{ dist = "uniform", low = -0.2, high = 0.2 }}

[validation]
references = [{{ type = "helix" }}]
runs = 2
seed = 99
"""


def small(optimizer: str = "cma") -> dict:
    import tomllib

    return tomllib.loads(SMALL.format(optimizer=optimizer))


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "t.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("optimizer", ["cma", "de"])
def test_same_seed_same_gains_local_dask_and_resumed(tmp_path: Path, optimizer: str) -> None:
    spec = parse_tune(small(optimizer))
    a = run_tune(spec, tmp_path / "a", progress=False)[0]
    assert len(a.history) == 15
    # stopped after the first generation's checkpoint, then resumed
    with pytest.raises(KeyboardInterrupt):
        run_tune(spec, tmp_path / "b", progress=False, stop_after=1)
    stored = pd.read_parquet(tmp_path / "b" / "checkpoints" / "blf.parquet")
    assert stored["generation"].max() == 0
    b = run_tune(spec, tmp_path / "b", progress=False, resume=True)[0]
    assert b.gains == a.gains
    pd.testing.assert_frame_equal(b.history, a.history)
    if optimizer == "cma":  # a 2-worker Dask cluster (threads: worker processes are slow here)
        c = run_tune(spec, tmp_path / "c", progress=False, scheduler="local", processes=False)[0]
        assert c.gains == a.gains
        pd.testing.assert_frame_equal(c.history, a.history)
    # a different seed searches elsewhere
    other = parse_tune(small(optimizer), seed=4)
    d = run_tune(other, tmp_path / "d", progress=False)[0]
    assert d.gains != a.gains
    # the preset file is what simulate --gains FILE and sweeps read
    g = load_preset_file(tmp_path / "a" / "blf.toml", BLF)
    assert g.to_dict() == a.gains
    val = pd.read_csv(tmp_path / "a" / "validation.csv")
    assert set(val["set"]) == {"tuning", "held-out"}
    assert set(val[val["set"] == "held-out"]["reference"]) == {"helix", "all"}
    for f in ("history.parquet", "convergence.png", "tradeoff.png", "tune.json"):
        assert (tmp_path / "a" / f).stat().st_size > 0


def test_resume_refuses_another_tuning(tmp_path: Path) -> None:
    from quadblf.errors import ConfigError

    spec = parse_tune(small())
    with pytest.raises(KeyboardInterrupt):
        run_tune(spec, tmp_path, progress=False, stop_after=1)
    with pytest.raises(ConfigError, match="resume"):
        run_tune(parse_tune(small(), seed=5), tmp_path, progress=False, resume=True)
    with pytest.raises(ConfigError, match="--resume"):
        run_tune(spec, tmp_path, progress=False)


def _runs_table(rows: list[tuple[int, str, int, float, float, float]]) -> pd.DataFrame:
    cols = {c: [] for c in ("candidate", "status", "violations", "rmse_x", "rmse_z",
                            "control_effort", "saturation_fraction")}  # fmt: skip
    for cand, status, viol, rx, rz, eff in rows:
        for k, v in zip(cols, (cand, status, viol, rx, rz, eff, 0.0), strict=True):
            cols[k].append(v)
    df = pd.DataFrame(cols)
    for a in ("y", "phi", "theta", "psi"):
        df[f"rmse_{a}"] = 0.0
    return df


def test_one_barrier_exit_ranks_below_every_feasible_candidate() -> None:
    spec = parse_tune(small())
    obj = spec.objective  # weights x 1, z 2, phi 0.01, effort 0.01, saturation 0.5
    runs = _runs_table(
        [
            # candidate 0: excellent tracking, but one run leaves a barrier
            (0, "completed", 0, 0.001, 0.001, 1.0),
            (0, "barrier_left", 0, 0.001, 0.001, 1.0),
            # candidate 1: poor tracking, feasible
            (1, "completed", 0, 3.0, 2.0, 50.0),
            (1, "completed", 0, 5.0, 4.0, 60.0),
            # candidate 2: completes, but violates a bound twice in one run
            (2, "completed", 2, 0.002, 0.002, 1.0),
            (2, "completed", 0, 0.002, 0.002, 1.0),
        ]
    )
    ev = score_runs(runs, 3, obj)
    # by hand: per-run score x + 2 z + 0.01 effort; mean over the candidate's runs
    s1 = np.mean([3.0 + 2 * 2.0 + 0.01 * 50.0, 5.0 + 2 * 4.0 + 0.01 * 60.0])
    s0 = 0.001 + 2 * 0.001 + 0.01 * 1.0
    s2 = 0.002 + 2 * 0.002 + 0.01
    assert ev.n_infeasible.tolist() == [1, 0, 1]
    np.testing.assert_allclose(ev.score, [s0, s1, s2], rtol=1e-12)
    np.testing.assert_allclose(
        ev.value, [1 + s0 / (1 + s0), s1 / (1 + s1), 1 + s2 / (1 + s2)], rtol=1e-12
    )
    assert ev.value[0] > ev.value[1] and ev.value[2] > ev.value[1]
    assert ev.value[0] < ev.value[2]  # same failures: the better score first
    # however large a feasible score, it stays below one failure
    assert candidate_value(0, 1e300) < candidate_value(1, 0.0) < candidate_value(1, 1e300)
    assert candidate_value(1, math.nan) < candidate_value(2, 0.0)


def test_quantile_statistic_by_hand() -> None:
    data = small()
    data["objective"] = {"rmse": {"x": 1.0}, "statistic": "quantile", "quantile": 0.75}
    obj = parse_tune(data).objective
    xs = [0.1, 0.4, 0.2, 0.9]
    runs = _runs_table([(0, "completed", 0, x, 0.0, 0.0) for x in xs])
    ev = score_runs(runs, 1, obj)
    # linear interpolation between order statistics: position 0.75 * 3 = 2.25
    srt = sorted(xs)
    assert ev.score[0] == pytest.approx(srt[2] + 0.25 * (srt[3] - srt[2]), rel=1e-12)


def test_objective_equals_statistics_of_simulate_time_series() -> None:
    spec = parse_tune(small())
    search = spec.search("blf")
    with Evaluator(spec) as ev:
        e = ev.evaluate(search, [search.start_gains()])
    sc = spec.scenarios[0]
    scores = []
    efforts = []
    for i in range(spec.runs):
        d = draw_run(sc, i)
        r = simulate(
            BLF(gains=BLF_MAMBO_GAINS, nominal=MAMBO),
            sc.reference,
            vehicle=MAMBO.with_errors(m=d["unc_m"]),
            plant=PlantSettings(rotor_saturation=True, noise_seed=int(d["noise_seed"]) % 2**52),
            settings=SimSettings(duration=2.0, dt=1e-3, controller_rate=200.0),
        )
        assert r.status.value == "completed"
        err = {a: r.desired(a) - r.state(a) for a in ("x", "y", "z", "phi")}
        rms = {a: float(np.sqrt(np.mean(v**2))) for a, v in err.items()}
        rms["phi"] = float(np.sqrt(np.mean(np.degrees(err["phi"]) ** 2)))
        effort = float(np.sum(np.sum(r.u[:-1] ** 2, axis=1) * np.diff(r.t)))
        sat = float(np.mean(r.rotor_out_of_range.any(axis=1)))
        efforts.append(effort)
        scores.append(
            rms["x"] + rms["y"] + 2 * rms["z"] + 0.01 * rms["phi"] + 0.01 * effort + 0.5 * sat
        )
    assert e.n_infeasible[0] == 0
    np.testing.assert_allclose(e.effort[0], np.mean(efforts), rtol=1e-9)
    np.testing.assert_allclose(e.score[0], np.mean(scores), rtol=1e-6)


def test_unit_cube_maps_log_and_linear_bounds() -> None:
    data = small()
    data["tune"]["controllers"] = ["pid"]
    data["controllers"] = {
        "pid": {"tune": ["kp_xy", "ki_xy"], "bounds": {"ki_xy": [0.0, 8.0], "kp_xy": [1.0, 100.0]}}
    }
    s = parse_tune(data).search("pid")
    g = s.from_unit(np.array([0.5, 0.25]))
    assert g["kp_xy"] == pytest.approx(10.0, rel=1e-12)  # geometric middle of [1, 100]
    assert g["ki_xy"] == pytest.approx(2.0, rel=1e-12)  # a gain that may be zero: linear
    np.testing.assert_allclose(s.to_unit(g), [0.5, 0.25], rtol=1e-12)


BAD = [
    ("[tune]\nbudget = 0\n", "tune.budget"),
    ("[tune]\noptimiser = 'cma'\n", "tune.optimiser"),
    ("[tune]\noptimizer = 'nelder'\n", "tune.optimizer"),
    ("[tune]\ncontrollers = ['nope']\n", "tune.controllers[0]"),
    ("[controllers.blf]\nbounds = { k1 = [900.0, 100.0] }\n", "controllers.blf.bounds.k1"),
    ("[controllers.blf]\nbounds = { k1 = [1000.0, 2000.0] }\n", "controllers.blf.bounds.k1"),
    ("[controllers.blf]\ntune = ['k99']\n", "controllers.blf.tune"),
    ("[controllers.blf]\nstart = 'fast'\n", "controllers.blf.start"),
    ("[objective]\nrmse = { x = -1.0 }\n", "objective.rmse.x"),
    ("[objective]\nstatistic = 'median'\n", "objective.statistic"),
    ("[scenario]\nreferences = [{ type = 'helix' }]\n", "validation.references[0]"),
    ("[scenario]\nduration = -1.0\n", "duration"),
    ("[tune]\nseed = 7\n[validation]\nseed = 7\n", "validation.seed"),
    ("[uncertainty]\nmass = 0.1\n", "uncertainty.mass"),
    ("[tune\n", "valid TOML"),
]


@pytest.mark.parametrize(("text", "field"), BAD)
def test_bad_tune_file_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, field: str
) -> None:
    out = tmp_path / "out"
    rc = main(["tune", str(_write(tmp_path, text)), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert field in err and err.count("\n") == 1
    assert not out.exists()


def test_bad_cli_values_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = _write(tmp_path, SMALL.format(optimizer="cma"))
    out = tmp_path / "out"
    from quadblf.sim.gpu import missing

    cases = [
        (["--backend", "gpu"], "--backend"),
        (["--budget", "-3"], "--budget"),
        (["--controller", "nope"], "--controller"),
        (["--seed", str(2**40)], "--seed"),
    ]
    if missing() is not None:  # no GPU here: one line naming what is missing
        cases.append((["--backend", "cuda"], "backend = 'cuda'"))
    for extra, field in cases:
        assert main(["tune", str(p), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert field in err and err.count("\n") == 1
        assert not out.exists()
    assert not any(f for f in os.listdir(tmp_path) if f != "t.toml")


def test_tuned_presets_are_the_shipped_equal_budget_files() -> None:
    """Every built-in controller declares the ``tuned`` preset of its package file, and
    every file comes from one tuning: same optimiser, evaluations, seed and objective."""
    import re
    import tomllib

    from quadblf.control import registry
    from quadblf.control.tuned_presets import tuned_file

    headers = set()
    for name in registry.names("compiled"):  # quadblf tune takes compiled controllers
        cls = registry.get(name)
        if cls.kind >= registry.USER_KIND_BASE:
            continue
        f = tuned_file(name)
        text = f.read_text(encoding="utf-8")
        data = tomllib.loads(text)
        assert data["controller"] == name
        # read back by the preset-file reader of simulate --gains FILE, independently
        with resources_path(f) as path:
            assert load_preset_file(path, cls) == cls.presets["tuned"]
        assert cls.presets["tuned"].to_dict() == data["gains"]
        assert cls.presets["tuned"] != registry.preset_gains(cls)  # the tuning moved them
        first, objective = text.splitlines()[:2]
        m = re.search(r"\('equal-budget'\): (\w+), (\d+) evaluations, seed (\d+)", first)
        assert m is not None, first
        headers.add((m.groups(), objective))
    assert len(headers) == 1, headers


def resources_path(traversable):  # a context manager giving a real path to package data
    from importlib.resources import as_file

    return as_file(traversable)


def test_the_example_tune_files_parse_to_what_docs_tuning_md_describes() -> None:
    """The two commented examples are read by the same parser as a user's file, and say
    what docs/tuning.md reports for them (a typo in an example is caught here, not by a
    user)."""
    from quadblf.control import registry
    from quadblf.tune.spec import load_tune

    examples = Path(__file__).parent.parent / "examples"
    blf = load_tune(examples / "tune_blf_mambo.toml")
    assert [s.name for s in blf.searches] == ["blf"]
    assert (blf.optimizer, blf.budget, blf.population, blf.seed, blf.runs) == (
        "cma",
        480,
        12,
        1,
        12,
    )
    assert blf.generations == 40
    assert [sc.reference.__class__.__name__ for sc in blf.scenarios] == [
        "PaperTrajectory",
        "Circle",
        "Step",
    ]
    assert all(sc.plant.rotor_saturation for sc in blf.scenarios)
    equal = load_tune(examples / "tune_equal_budget.toml")
    assert sorted(s.name for s in equal.searches) == sorted(
        n for n in registry.names() if "tuned" in registry.get(n).presets
    )
    assert (equal.budget, equal.runs) == (300, 6)
