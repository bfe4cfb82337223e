"""Host controllers (MPC, CBF filters, user policies) in sweeps, certify and tune.

The reference computation is the compiled batch, run independently: a compiled law
wrapped as a host controller whose policy passes the law's command through must give
the compiled rows of a sweep exactly, in wind, noise, rotor limits and a mass error.
A host run that dropped its wind, took another draw's series, or another noise seed,
would break the equality. Certify's starts of a host controller are checked against
the desired attitude its own first call reports.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadblf import simulate
from quadblf.control import CBF, MPC, Backstepping
from quadblf.control.host import HostController, passthrough
from quadblf.errors import ConfigError
from quadblf.model.parameters import MAMBO
from quadblf.sim.settings import SimSettings
from quadblf.sweep import draw_run, parse_sweep, run_sweep
from quadblf.sweep.batch_runs import metrics_for_scenarios

WINDY = {
    "sweep": {"runs": 3, "seed": 4},
    "controllers": ["backstepping"],
    "scenario": {"duration": 2.0, "rotor_saturation": True},
    "uncertainty": {"m": {"dist": "uniform", "low": -0.2, "high": 0.2}},
    "wind": {
        "mean_speed": {"dist": "uniform", "low": 1.0, "high": 3.0},
        "turbulence": True,
        "gust_amplitude": {"dist": "uniform", "low": 0.0, "high": 1.0},
        "gust_start": 0.5,
        "gust_duration": 1.0,
    },
    "noise": {"phi": 0.002, "z": 0.005},
}


def test_a_sweep_flies_a_wrapped_law_on_the_host_as_the_compiled_batch() -> None:
    """Rows equal, in 2 worker processes, and the wind acted (still air differs)."""
    spec = parse_sweep(WINDY)
    draws = [draw_run(spec, i) for i in range(3)]
    law = Backstepping(nominal=MAMBO)
    wrapped = HostController(policy=passthrough, inner=law, rate=1000.0)
    (compiled,), (host,) = metrics_for_scenarios([spec], [law, wrapped], draws, threads=2)
    pd.testing.assert_frame_equal(compiled, host)
    still = parse_sweep({k: v for k, v in WINDY.items() if k != "wind"})
    ((calm,),) = metrics_for_scenarios([still], [wrapped], draws, threads=1)
    assert not np.allclose(calm["rmse_x"], host["rmse_x"])
    with pytest.raises(ConfigError, match="backend"):
        metrics_for_scenarios([spec], [wrapped], draws[:1], backend="cuda")


def test_a_sweep_file_takes_mpc_and_filters_designed_on_table_i() -> None:
    spec = parse_sweep(
        {
            "sweep": {"runs": 1},
            "controllers": [{"type": "cbf", "inner": "pid", "rate": 100.0}, {"type": "mpc"}],
        }
    )
    cbf, mpc = (e.controller for e in spec.controllers)
    assert isinstance(cbf, CBF) and isinstance(mpc, MPC)
    assert cbf.nominal == MAMBO and cbf.inner.nominal == MAMBO and mpc.nominal == MAMBO
    assert cbf.inner.name == "pid" and cbf.rate == 100.0
    with pytest.raises(ConfigError) as info:
        parse_sweep(
            {
                "sweep": {"runs": 1},
                "controllers": ["blf", {"type": "mpc", "rate": 70.0}],
                "scenario": {"dt": 0.001},
            }
        )
    assert info.value.field == "controllers[1].rate" and "whole number of steps" in str(info.value)


CBF_SWEEP = """
[sweep]
name = "host-dask"
runs = 3
seed = 11
chunk_size = 2
[[controllers]]
type = "backstepping"
[[controllers]]
type = "cbf"
inner = "backstepping"
[scenario]
duration = 1.5
rotor_saturation = true
[uncertainty]
m = { dist = "uniform", low = -0.2, high = 0.2 }
[wind]
mean_speed = { dist = "uniform", low = 0.0, high = 2.0 }
[noise]
z = 0.005
"""


def test_a_host_controller_sweep_gives_the_same_table_on_dask(tmp_path) -> None:
    """Dask's workers are daemons, which may not start processes: their host runs fly in
    the worker itself, and the table is the local one."""
    import tomllib

    spec = parse_sweep(tomllib.loads(CBF_SWEEP))
    local = run_sweep(spec, tmp_path / "local", progress=False)
    dask = run_sweep(spec, tmp_path / "dask", scheduler="local", n_workers=2, progress=False)
    pd.testing.assert_frame_equal(local, dask)
    assert set(local["controller"]) == {"backstepping", "cbf"}
    assert (local["status"] == "completed").all()


@pytest.mark.parametrize("kind", ["mpc", "cbf"])
def test_certify_starts_of_a_host_controller_have_the_sampled_errors(kind) -> None:
    """The errors of a certify start, measured against the desired attitude the
    controller's own first call reports, are the sampled ones."""
    from quadblf.certify import start_states
    from quadblf.references import Circle

    ref = Circle(radius=0.5, omega=2.0, yaw=0.6)  # 2 m/s^2 at t = 0: tilted in roll and pitch
    ctrl = MPC(nominal=MAMBO) if kind == "mpc" else CBF(inner=Backstepping(), rate=1000.0)
    e = np.array([[0.05, -0.04, 0.1, 0.2, -0.03, 0.02]])
    x0, settled = start_states(ctrl, ref, e)
    assert settled.all()
    r = simulate(ctrl, reference=ref, x0=x0[0], settings=SimSettings(duration=0.02))
    d = r.diagnostics
    p = ref.evaluate(np.array([0.0]))
    actual = [
        r.x[0, 0] - d["phi_d"][0],
        r.x[0, 2] - d["theta_d"][0],
        r.x[0, 4] - p.yaw[0],
        r.x[0, 6] - p.position[0, 2],
        r.x[0, 8] - p.position[0, 0],
        r.x[0, 10] - p.position[0, 1],
    ]
    np.testing.assert_allclose(actual, e[0], atol=1e-9)
    assert min(abs(d["phi_d"][0]), abs(d["theta_d"][0])) > 0.05  # neither is level


def test_tune_searches_a_host_controller_and_scores_what_simulate_flies() -> None:
    """A tune file may name a filter with its inner controller; a candidate's row is
    the metrics of ``simulate`` of that candidate on the tuning scenario."""
    from quadblf.model.dynamics import PlantSettings
    from quadblf.results.metrics import summary
    from quadblf.tune.run import Evaluator
    from quadblf.tune.spec import parse_tune

    spec = parse_tune(
        {
            "tune": {"controllers": ["cbf"], "budget": 5, "population": 5, "runs": 1},
            "controllers": {
                "cbf": {"settings": {"inner": "pid"}, "tune": ["lam_attitude", "lam_altitude"]}
            },
            "scenario": {"duration": 1.0, "rotor_saturation": True},
        }
    )
    search = spec.search("cbf")
    g = search.from_unit(np.array([0.2, 0.9]))
    cand = search.controller(g)
    assert cand.inner.name == "pid" and cand.inner.nominal == MAMBO
    assert cand.gains.lam_attitude == pytest.approx(g["lam_attitude"])
    with Evaluator(spec) as ev:
        rows = ev.runs(search, [g, search.start_gains()])
    for k, gains in enumerate([g, search.start_gains()]):
        r = simulate(
            search.controller(gains),
            plant=PlantSettings(rotor_saturation=True),
            settings=SimSettings(duration=1.0),
        )
        s = summary(r, tol=spec.scenarios[0].convergence_tol)
        for a in ("x", "z", "theta"):
            assert rows.loc[k, f"rmse_{a}"] == pytest.approx(s["rmse"][a], rel=1e-12), a


def test_simulate_host_runs_refuses_what_it_cannot_fly_naming_the_field() -> None:
    from quadblf.model.dynamics import PlantSettings
    from quadblf.sim.batch import Run, simulate_host_runs

    wrapped = HostController(policy=passthrough, inner=Backstepping(), rate=1000.0)
    short = SimSettings(duration=0.01)
    with pytest.raises(ConfigError) as info:
        simulate_host_runs([Run(wrapped), Run(Backstepping())], settings=short)
    assert info.value.field == "runs[1].controller"
    with pytest.raises(ConfigError) as info:
        simulate_host_runs([Run(wrapped)], winds=[None, None], settings=short)
    assert info.value.field == "winds"
    with pytest.raises(ConfigError) as info:  # wind on a plant without drag does nothing
        simulate_host_runs([Run(wrapped)], winds=[np.ones((5, 3))], settings=short)
    assert info.value.field == "plant.drag_area"
    with pytest.raises(ConfigError) as info:
        simulate_host_runs(
            [Run(wrapped, plant=PlantSettings(drag_area=0.01))],
            winds=[np.ones((5, 2))],
            settings=short,
        )
    assert info.value.field == "winds[0]"


def test_the_bounds_sections_tuned_presets_come_from_one_budget() -> None:
    """The two tune files differ only in their name, controllers and the filter's inner
    controller; every method's package preset loads as its controller's gains, was
    written by that tuning (its header's optimiser, evaluations and seed) and moved
    away from the default preset."""
    import re
    import tomllib
    from importlib import resources
    from pathlib import Path

    from quadblf.config import load_preset_file
    from quadblf.control import registry
    from quadblf.experiments.bounds_study import METHODS, tuned_file_name, tuned_gains

    examples = Path(__file__).parent.parent / "examples"
    a = tomllib.loads((examples / "tune_bounds.toml").read_text())
    b = tomllib.loads((examples / "tune_bounds_cbf_pid.toml").read_text())
    assert {k: v for k, v in a.items() if k not in ("tune", "controllers")} == {
        k: v for k, v in b.items() if k not in ("tune", "controllers")
    }
    drop = ("name", "controllers")
    assert {k: v for k, v in a["tune"].items() if k not in drop} == {
        k: v for k, v in b["tune"].items() if k not in drop
    }
    assert a["controllers"]["cbf"]["settings"]["inner"] == "backstepping"
    assert b["controllers"]["cbf"] == {"settings": {"inner": "pid"}}
    budget = (a["tune"]["optimizer"], str(a["tune"]["budget"]), str(a["tune"]["seed"]))
    for method in METHODS:
        name = "cbf" if method.startswith("cbf") else method
        cls = registry.get(name)
        f = resources.files("quadblf.experiments") / "bounds_tuned" / tuned_file_name(method)
        text = f.read_text(encoding="utf-8")
        assert tomllib.loads(text)["controller"] == name
        m = re.search(r"\('bounds(?:-cbf-pid)?'\): (\w+), (\d+) evaluations, seed (\d+)", text)
        assert m is not None and m.groups() == budget, (method, text.splitlines()[0])
        with resources.as_file(f) as path:
            assert load_preset_file(path, cls) == tuned_gains(method)
        start = a["controllers"].get(name, {}).get("preset", cls.default_preset)
        assert tuned_gains(method) != registry.preset_gains(cls, start), method


@pytest.mark.parametrize(
    ("controllers", "field"),
    [
        ({"cbf": {"settings": {"inner": "mpc"}}}, "controllers.cbf.settings.inner"),
        ({"mpc": {"settings": {"horizon": 2}}}, "controllers.mpc.settings.horizon"),
        ({"mpc": {"settings": {"rate": 70.0}}}, "controllers.mpc.settings.rate"),
        ({"cbf": {"preset": "nope"}}, "controllers.cbf.preset"),
    ],
)
def test_a_tune_files_host_settings_are_named_as_written(controllers, field) -> None:
    from quadblf.tune.spec import parse_tune

    with pytest.raises(ConfigError) as info:
        parse_tune({"tune": {"controllers": list(controllers)}, "controllers": controllers})
    assert info.value.field == field
