"""The controller registry: a controller defined in this file, and nowhere else, runs
through simulate, batches, sweeps and the CLI; bad or unregistered controllers are
refused before anything runs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadblf import MAMBO, Backstepping, PlantSettings, SimSettings, simulate
from quadblf import _layout as L
from quadblf._compile.jit import kernel
from quadblf.cli import main
from quadblf.control import Controller, Gains, register, registry, unregister
from quadblf.errors import ConfigError
from quadblf.references import Hover
from quadblf.sim.batch import BatchInputs, Run, pack_runs, simulate_arrays, simulate_batch
from quadblf.sweep import parse_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]

# --- a throwaway controller: a PID on z, attitude held level ---------------------------
# z'' = g - U1 c(phi) c(theta) / m; with U1 = m (g - kp e - ki I + kd z') / (c c),
# e = z_d - z, I' = e: z'' = kp e + ki I - kd z', with U1 held over each step (ZOH).

G_KP, G_KI, G_KD, G_IMAX = range(L.C_EXTRA, L.C_EXTRA + 4)


@kernel
def _pid_z_law(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag):
    e = r[L.REF_Z] - x[6]
    xcdot[0] = e
    if not at_sample:
        return L.CODE_OK, -1, 0.0
    m = C[L.C_NOM + 0]
    g = C[L.C_NOM + 4]
    cc = math.cos(x[0]) * math.cos(x[2])
    u_out[0] = m * (g - C[G_KP] * e - C[G_KI] * xc[0] + C[G_KD] * x[7]) / cc
    u_out[1] = -C[L.C_NOM + 1] * (100.0 * x[0] + 20.0 * x[1])
    u_out[2] = -C[L.C_NOM + 2] * (100.0 * x[2] + 20.0 * x[3])
    u_out[3] = -C[L.C_NOM + 3] * (100.0 * x[4] + 20.0 * x[5])
    return L.CODE_OK, -1, 0.0


@kernel
def _clamp(C, xc):
    lim = C[G_IMAX]
    if xc[0] > lim:
        xc[0] = lim
        return 1
    if xc[0] < -lim:
        xc[0] = -lim
        return 1
    return 0


@dataclass(frozen=True)
class _ZGains(Gains):
    kp: float = 4.0
    ki: float = 1.0
    kd: float = 3.0
    i_max: float = 1e6
    nonnegative = frozenset({"ki"})


@dataclass(frozen=True, kw_only=True)
class Throwaway(Controller):
    name = "throwaway"
    law = staticmethod(_pid_z_law)
    constrain = staticmethod(_clamp)
    states_need_plant = True
    uses_command_filter = False
    extra_states = ("i_z",)
    presets = {"soft": _ZGains(), "stiff": _ZGains(kp=16.0, kd=8.0)}
    default_preset = "soft"
    gains: _ZGains = field(default_factory=_ZGains)

    def _pack_extra(self, C, vehicle):
        C[G_KP : G_KP + 4] = self.gains.as_array()

    def diagnostic_names(self):
        return ()


@pytest.fixture(scope="module", autouse=True)
def registered():
    register(Throwaway)
    yield
    unregister("throwaway")


HOVER = Hover(position=(0.0, 0.0, 0.5))  # z_d = 0.5 m below the start, the origin
ORIGIN = np.zeros(12)  # (simulate() would start on the reference: no error to close)


def _zoh_z(g: _ZGains, n: int, h: float) -> np.ndarray:
    """z at the steps of the sampled closed loop, in closed form (the test's own computation).

    Over a step the acceleration a = kp e_k + ki I_k - kd v_k is constant, so
    z = z_k + v_k s + a s^2/2 and I = I_k + (0.5 - z_k) s - v_k s^2/2 - a s^3/6
    exactly: polynomials of degree <= 3 that RK4 integrates without error.
    """
    z = np.zeros(n + 1)
    v = i = 0.0
    for k in range(n):
        e = 0.5 - z[k]
        a = g.kp * e + g.ki * i - g.kd * v
        z[k + 1] = z[k] + v * h + 0.5 * a * h * h
        i += e * h - 0.5 * v * h * h - a * h**3 / 6.0
        v += a * h
    return z


def _linear_z(g: _ZGains, t: np.ndarray) -> np.ndarray:
    """z(t) of the continuous closed loop, by scipy."""

    def f(_t, s):
        z, v, i = s
        e = 0.5 - z
        return [v, g.kp * e + g.ki * i - g.kd * v, e]

    sol = solve_ivp(f, (0, t[-1]), [0.0, 0.0, 0.0], t_eval=t, rtol=1e-11, atol=1e-13)
    return sol.y[0]


def test_registered_controller_runs_and_matches_the_closed_form_loop():
    res = simulate(Throwaway(), HOVER, settings=SimSettings(duration=5.0), x0=ORIGIN)
    assert res.status.value == "completed"
    assert res.controller_state_names == ("i_z",)
    z = res.state("z")
    assert np.max(np.abs(z - _zoh_z(Throwaway().gains, 5000, 1e-3))) < 1e-12
    # and, to first order in the step, the continuous loop
    assert np.max(np.abs(z - _linear_z(Throwaway().gains, res.t))) < 1e-3
    # attitude stays level, the integrator is a state of the run
    assert np.max(np.abs(res.x[:, [0, 2, 4]])) < 1e-12
    assert res.controller_states[-1, 0] == pytest.approx(
        np.trapezoid(0.5 - res.state("z"), res.t), rel=1e-6
    )


def test_constraint_hook_runs_after_each_step():
    gains = _ZGains(i_max=0.05)
    res = simulate(Throwaway(gains=gains), HOVER, settings=SimSettings(duration=3.0), x0=ORIGIN)
    assert res.projection_clips > 0
    assert np.max(res.controller_states[:, 0]) <= 0.05 + 1e-15


def test_batch_of_mixed_controllers_is_the_single_runs():
    runs = [
        Run(Throwaway(), HOVER),
        Run(Backstepping(), HOVER, plant=PlantSettings(rotor_saturation=True)),
        Run(Throwaway(gains=Throwaway.presets["stiff"]), HOVER, vehicle=MAMBO.with_errors(m=0.1)),
    ]
    settings = SimSettings(duration=2.0)
    out = simulate_batch(runs, settings=settings, record="all")
    for i, run in enumerate(runs):
        single = simulate(
            run.controller, run.reference, vehicle=run.vehicle, plant=run.plant, settings=settings
        )
        assert np.array_equal(out.result(i).x, single.x)
        assert np.array_equal(out.result(i).controller_states, single.controller_states)
    assert list(out.to_dataframe()["status"]) == ["completed"] * 3


def test_sweep_accepts_the_registered_controller(tmp_path):
    text = """
[sweep]
runs = 4
seed = 3
chunk_size = 2
[[controllers]]
type = "throwaway"
gain_set = "stiff"
[[controllers]]
type = "backstepping"
[scenario]
duration = 2.0
reference = { type = "hover", position = [0.0, 0.0, 0.5] }
[uncertainty]
m = { dist = "uniform", low = -0.1, high = 0.1 }
"""
    spec = parse_sweep(tomllib.loads(text))
    table = run_sweep(spec, tmp_path / "s", progress=False)
    assert sorted(set(table["controller"])) == ["backstepping", "throwaway"]
    assert len(table) == 8 and set(table["status"]) == {"completed"}


def test_cli_knows_the_registered_controller(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["simulate", "--controller", "throwaway", "--duration", "1", "--out", str(out)])
    assert code == 0
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["settings"]["controller"]["controller"] == "throwaway"


def test_config_preset_and_overrides(tmp_path):
    from quadblf.config import load_config

    f = tmp_path / "c.toml"
    f.write_text('[controller]\ntype = "throwaway"\n[gains]\npreset = "stiff"\nkd = 5.0\n')
    cfg = load_config(f)
    assert cfg.controller.gains == _ZGains(kp=16.0, kd=5.0)
    f.write_text('[controller]\ntype = "throwaway"\n[gains]\npreset = "wobbly"\n')
    with pytest.raises(ConfigError, match=r"gains\.preset.*soft, stiff"):
        load_config(f)


# --- what the registry refuses ---------------------------------------------------------


def test_unregistered_controller_is_refused_before_the_run():
    @dataclass(frozen=True, kw_only=True)
    class Stray(Throwaway):
        name = "stray"

    with pytest.raises(ConfigError, match="registered controller"):
        simulate(Stray(), HOVER)
    with pytest.raises(ConfigError, match="registered controller"):
        Run(Stray(), HOVER)


def test_unknown_names_and_kinds_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="one of backstepping, adaptive, blf"):
        registry.get("pid2")
    packed = pack_runs([Run(Backstepping(), HOVER)])
    C = packed.C.copy()
    C[0, L.C_KIND] = 77.0
    with pytest.raises(ConfigError, match=r"C\[0, kind\]"):
        simulate_arrays(BatchInputs(P=packed.P, C=C, R=packed.R, y0=packed.y0))
    f = tmp_path / "c.toml"
    f.write_text('[controller]\ntype = "nosuch"\n')
    assert main(["simulate", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
    with pytest.raises(ConfigError, match="controllers\\[0\\].type"):
        parse_sweep(tomllib.loads('[[controllers]]\ntype = "nosuch"\n'))


def test_a_second_class_cannot_take_a_registered_name():
    @dataclass(frozen=True, kw_only=True)
    class Impostor(Throwaway):
        pass

    Impostor.__qualname__ = "Impostor"
    with pytest.raises(ConfigError, match="name"):
        register(Impostor)
    assert registry.get("throwaway") is Throwaway


def test_incomplete_declarations_are_refused():
    @dataclass(frozen=True, kw_only=True)
    class NoLaw(Controller):
        name = "nolaw"

        def _pack_extra(self, C, vehicle):
            pass

    with pytest.raises(ConfigError, match="law"):
        register(NoLaw)

    @dataclass(frozen=True, kw_only=True)
    class BadName(Throwaway):
        name = "Bad Name"

    with pytest.raises(ConfigError, match="lower-case identifier"):
        register(BadName)


def test_user_kind_is_the_same_in_every_process():
    code = (
        "import sys; sys.path.insert(0, 'examples'); import custom_controller as c; "
        "print(c.PDHover.kind)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert int(out.stdout) == registry.user_kind("pd_hover") >= registry.USER_KIND_BASE


# --- the parametrisation of the tests derives from the registry ---------------------------


@pytest.mark.parametrize("name", [n for n in registry.names()])
def test_every_registered_controller_holds_a_hover(name):
    cls = registry.get(name)
    ctrl = registry.make(cls)
    res = simulate(
        ctrl, Hover(position=(0.0, 0.0, 0.0)), plant=PlantSettings(rotor_saturation=True)
    )
    assert res.status.value == "completed"
    assert np.max(np.abs(res.x[:, [6, 8, 10]])) < 1e-6  # it stays where it started


# --- a controller in the user's own file -------------------------------------------------


def test_custom_controller_example_runs():
    out = subprocess.run(
        [sys.executable, "examples/custom_controller.py", "12"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    lines = dict(
        (k.strip(), v.strip()) for k, v in (ln.split(":", 1) for ln in out.stdout.splitlines())
    )
    assert lines["pd_hover"].startswith("completed"), out.stdout


def test_plugin_from_the_cli(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "o"
    argv = ["--plugin", "examples/custom_controller.py", "simulate", "--controller", "pd_hover"]
    assert main([*argv, "--trajectory", "circle", "--duration", "2", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["status"] == "completed"
    assert main(["--plugin", "no/such/file.py", "simulate", "--out", str(tmp_path / "p")]) == 2
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
def test_plugin_sweep_on_dask_workers_equals_in_process(tmp_path, monkeypatch):
    """Workers import the plugin themselves; the table does not depend on where runs ran."""
    monkeypatch.chdir(ROOT)
    text = """
[sweep]
runs = 4
seed = 5
chunk_size = 2
plugins = ["examples/custom_controller.py"]
[[controllers]]
type = "pd_hover"
[scenario]
duration = 3.0
reference = { type = "circle" }
[uncertainty]
m = { dist = "uniform", low = -0.2, high = 0.2 }
"""
    spec = parse_sweep(tomllib.loads(text))
    a = run_sweep(spec, tmp_path / "a", progress=False)
    b = run_sweep(spec, tmp_path / "b", progress=False, scheduler="local", n_workers=2)
    cols = [c for c in a.columns if c != "wall_time"]
    assert a[cols].equals(b[cols])


def test_a_plugin_file_imported_as_a_plugin_and_run_as_a_script_share_no_cache_entries():
    """numba names cache entries after the file, not the module: a controller file loaded
    by load_plugin (module quadblf_plugin_...) and the same file run under another module
    name (a script) must not load each other's compiled code (that failed with
    ModuleNotFoundError: the second process re-imports the module the first recorded), and
    a file run by runpy.run_path must not leave cache entries the next run cannot load."""
    example = str(Path(__file__).parent.parent / "examples" / "custom_controller.py")
    fly = (
        "from quadblf import SimSettings, simulate; from quadblf.references import Hover; "
        "r = simulate(C(), Hover(), settings=SimSettings(duration=0.02)); "
        "assert r.status.value == 'completed', r"
    )
    as_plugin = f"from quadblf.plugins import load_plugin; C = load_plugin({example!r}).PDHover; "
    as_script = (
        f"import runpy; C = runpy.run_path({example!r}, run_name='a_user_script')['PDHover']; "
    )
    # the script twice: a file run by runpy.run_path is a module only while it runs, and
    # kernels numba cached for it could not be loaded by the next process
    for code in (as_plugin, as_script, as_script, as_plugin):
        out = subprocess.run([sys.executable, "-c", code + fly], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
