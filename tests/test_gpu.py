"""The CUDA backend, tested without a GPU (CI has none).

* PTX: the full GPU batch kernel of one controller, and the law side of
  every registered controller (``controller_start``, which calls the law and
  the reference, and ``controller_constrain``), compile to PTX for compute
  capability 9.0 with numba-cuda's NVVM: no device or driver involved.
  Compiling every controller's full kernel takes about 35 s each here, too
  long for every CI run; the loop around the law is the same code for all.
* Simulator: numba-cuda's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) runs
  the GPU kernel as Python, thread by thread, with ``NUMBA_DISABLE_JIT=1`` so
  that every function it calls is the plain Python source numba-cuda
  compiles. Short runs of every controller (wind, motor lag, saturation,
  measurement noise, a recorded run, a run ending early, two launches)
  must give the statuses, metrics and record of the compiled CPU backend,
  bit for bit. Both environment variables are read when numba is imported,
  hence the subprocess.
* Without a GPU, ``backend="cuda"`` raises one clear error naming what is
  missing, in the API and in the CLI.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import quadblf.sim.gpu as gpu
from quadblf.control import registry
from quadblf.errors import BackendUnavailableError, ConfigError
from quadblf.sim.batch import simulate_batch

HAS_NUMBA_CUDA = gpu.importlib.util.find_spec("numba_cuda") is not None
needs_numba_cuda = pytest.mark.skipif(
    not HAS_NUMBA_CUDA, reason="numba-cuda is not installed (pip install '.[test]' brings it)"
)

# Inputs shared by the simulator subprocess and the CPU runs of this process.
BUILD = textwrap.dedent(
    """
    import numpy as np
    from quadblf import SimSettings, VehicleParams
    from quadblf import _layout as L
    from quadblf.sim.batch import BatchInputs, Run, pack_runs, simulate_arrays
    from quadblf.control import registry
    from quadblf.model.disturbances import WIND_DT, wind_series
    from quadblf.model.dynamics import PlantSettings

    SETTINGS = SimSettings(duration=0.12, tilt_limit=0.06)


    def build(name):
        ctrl = registry.make(name)
        runs = [
            Run(ctrl),
            Run(
                ctrl,
                vehicle=VehicleParams(m=0.075),
                plant=PlantSettings(
                    rotor_saturation=True, motor_time_constant=0.02, drag_area=0.008
                ),
            ),
            Run(ctrl, plant=PlantSettings(noise_std={"x": 0.02, "phi": 0.003}, noise_seed=7)),
            Run(ctrl, vehicle=VehicleParams(m=0.045), x0=[0.05, 4.0] + [0.0] * 10),
        ]
        packed = pack_runs(runs)
        P = packed.P.copy()
        P[1, L.P_WDT] = WIND_DT
        wind = wind_series(
            0.2, mean_speed=4.0, turbulence=True, gust_amplitude=2.0, gust_start=0.02,
            gust_duration=0.05, seed=3,
        )[None]
        inputs = BatchInputs(
            P=P, C=packed.C, R=packed.R, y0=packed.y0, bounds=packed.bounds, wind=wind,
            wind_index=np.array([-1, 0, -1, -1]),
        )
        return runs, inputs


    def run(name, backend):
        runs, inputs = build(name)
        b = simulate_arrays(
            inputs, settings=SETTINGS, record=[1, 3], runs=runs, backend=backend, chunk_size=3
        )
        out = {"values": b.values}
        for i, r in b.results.items():
            for f in ("x", "u", "u_applied", "rotor_speeds", "controller_states"):
                out[f"{i}.{f}"] = getattr(r, f)
        return out, [str(s) for s in b.status]
    """
)

SIM_SCRIPT = BUILD + textwrap.dedent(
    """
    import json, sys
    import numba
    from numba.core import config
    assert config.ENABLE_CUDASIM and config.DISABLE_JIT
    arrays, statuses = {}, {}
    for name in json.loads(sys.argv[2]):
        out, statuses[name] = run(name, "cuda")
        arrays.update({f"{name}.{k}": v for k, v in out.items()})
    np.savez(sys.argv[1], **arrays)
    print(json.dumps(statuses))
    """
)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    path = tmp_path_factory.mktemp("cudasim") / "runs.npz"
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1", "NUMBA_DISABLE_JIT": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", SIM_SCRIPT, str(path), json.dumps(registry.names("compiled"))],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return np.load(path), json.loads(proc.stdout.strip().splitlines()[-1])


@needs_numba_cuda
@pytest.mark.parametrize("name", registry.names("compiled"))
def test_simulated_gpu_kernel_equals_cpu_backend(simulated, name):
    arrays, statuses = simulated
    namespace: dict = {}
    exec(BUILD, namespace)
    out, status = namespace["run"](name, "cpu")
    assert statuses[name] == status
    for key, v in out.items():
        np.testing.assert_array_equal(arrays[f"{name}.{key}"], v, err_msg=key)


@pytest.mark.skipif(
    gpu.missing() is not None,
    # what is missing, by name: a GPU machine that lacks numba-cuda or a driver says so
    reason=f"needs a usable CUDA GPU: {gpu.missing()}",
)
@pytest.mark.parametrize("name", registry.names("compiled"))
def test_gpu_hardware_agrees_with_cpu_backend(name):
    """On a real GPU: the same statuses; metrics and records within a relative 1e-9.

    libdevice's trig and NVVM's fused multiply-adds change the last bits, and
    these short runs (none chaotic, the tilt-limit ends far past the
    threshold) keep the difference small; see docs/gpu.md.
    """
    namespace: dict = {}
    exec(BUILD, namespace)
    cpu, cpu_status = namespace["run"](name, "cpu")
    dev, dev_status = namespace["run"](name, "cuda")
    assert dev_status == cpu_status
    for key, v in cpu.items():
        np.testing.assert_allclose(dev[key], v, rtol=1e-9, atol=1e-12, err_msg=key)


@needs_numba_cuda
def test_simulated_runs_cover_both_ends(simulated):
    """The comparison above is worth something only if runs end both ways."""
    _, statuses = simulated
    every = [s for st in statuses.values() for s in st]
    assert "completed" in every
    assert "tilt_limit" in every


@needs_numba_cuda
def test_full_kernel_compiles_to_ptx():
    ptx = gpu.compile_ptx("backstepping", cc=(9, 0))
    assert ".target sm_90" in ptx
    assert ".entry" in ptx  # a kernel, not only device functions


START_SIG = (
    "Tuple((i8, i8, f8))(f8[::1], f8[::1], f8[::1], f8, f8[::1], f8[::1], f8[::1], "
    "f8[::1], f8[::1])"
)


@needs_numba_cuda
@pytest.mark.parametrize("name", registry.names("compiled"))
def test_controller_law_compiles_to_ptx(name):
    from numba import cuda

    k = registry.get(name).kernels()
    with gpu._compute_capability((9, 0)):
        start, _ = cuda.compile_ptx(k.start.py_func, START_SIG, device=True, cc=(9, 0))
        constrain, _ = cuda.compile_ptx(
            k.constrain.py_func, "i8(f8[::1], f8[::1])", device=True, cc=(9, 0)
        )
    for ptx in (start, constrain):
        assert ".target sm_90" in ptx
        assert ".func" in ptx


@needs_numba_cuda
def test_compile_ptx_leaves_the_device_lookup_alone():
    import numba.cuda.dispatcher as dispatcher

    before = dispatcher.get_current_device
    with pytest.raises(RuntimeError), gpu._compute_capability((8, 0)):
        assert dispatcher.get_current_device().compute_capability == (8, 0)
        raise RuntimeError
    assert dispatcher.get_current_device is before


TINY_SWEEP = textwrap.dedent(
    """
    [sweep]
    name = "tiny"
    runs = 3
    seed = 5
    [[controllers]]
    type = "backstepping"
    [[controllers]]
    type = "pid"
    [scenario]
    duration = 0.03
    rotor_saturation = true
    [uncertainty]
    m = { dist = "uniform", low = -0.3, high = 0.3 }
    [wind]
    drag_area = 0.008
    mean_speed = { dist = "uniform", low = 0.0, high = 3.0 }
    turbulence = true
    """
)

CLI_SCRIPT = textwrap.dedent(
    """
    import sys
    from numba.core import config
    assert config.ENABLE_CUDASIM and config.DISABLE_JIT
    import quadblf.sim.gpu as gpu
    from quadblf.cli import main
    launches = []
    simulate_groups = gpu.simulate_groups
    def counting(*args, **kwargs):
        launches.append(1)
        return simulate_groups(*args, **kwargs)
    gpu.simulate_groups = counting
    status = main(sys.argv[1:])
    print("GPU batches:", len(launches))
    sys.exit(status)
    """
)


@needs_numba_cuda
def test_cli_sweep_backend_cuda_on_the_simulator_equals_cpu(tmp_path):
    """``quadblf sweep --backend cuda`` reaches the GPU kernel and writes the CPU's results."""
    import pandas as pd

    sweep = tmp_path / "tiny.toml"
    sweep.write_text(TINY_SWEEP)
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1", "NUMBA_DISABLE_JIT": "1"}
    tables, batches = {}, {}
    for backend in ("cpu", "cuda"):
        out = tmp_path / backend
        proc = subprocess.run(
            [sys.executable, "-W", "ignore", "-c", CLI_SCRIPT, "sweep", str(sweep)]
            + ["--out", str(out), "--backend", backend],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        batches[backend] = proc.stdout.strip().splitlines()[-1]
        tables[backend] = pd.read_parquet(out / "results.parquet")
    assert batches == {"cpu": "GPU batches: 0", "cuda": "GPU batches: 2"}  # one a controller
    assert len(tables["cuda"]) == 6
    pd.testing.assert_frame_equal(tables["cuda"], tables["cpu"])


def _no_gpu_here() -> bool:
    return gpu.missing() is not None


@pytest.mark.skipif(not _no_gpu_here(), reason="this machine can run the CUDA backend")
def test_cuda_backend_without_gpu_names_what_is_missing():
    from quadblf import Backstepping
    from quadblf.sim.batch import Run

    with pytest.raises(BackendUnavailableError) as info:
        simulate_batch([Run(Backstepping())], backend="cuda")
    assert isinstance(info.value, ValueError)
    text = str(info.value)
    assert "backend" in text and "cuda" in text
    if HAS_NUMBA_CUDA:
        assert "CUDA driver" in text or "CUDA device" in text
    else:
        assert "numba-cuda" in text


def test_missing_numba_cuda_is_named(monkeypatch):
    monkeypatch.setattr(gpu.importlib.util, "find_spec", lambda name: None)
    why = gpu.missing()
    assert why is not None and "numba-cuda" in why and "quadblf[cuda]" in why
    with pytest.raises(BackendUnavailableError, match="numba-cuda"):
        gpu.require_cuda()
    with pytest.raises(BackendUnavailableError, match="numba-cuda"):
        gpu.compile_ptx("backstepping")


def test_unknown_backend_is_refused():
    from quadblf import Backstepping
    from quadblf.sim.batch import Run

    with pytest.raises(ConfigError, match="backend"):
        simulate_batch([Run(Backstepping())], backend="gpu")


@pytest.mark.skipif(not _no_gpu_here(), reason="this machine can run the CUDA backend")
def test_cli_sweep_backend_cuda_without_gpu(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        textwrap.dedent(
            """
            [sweep]
            name = "tiny"
            runs = 2
            [[controllers]]
            type = "backstepping"
            [scenario]
            duration = 0.01
            """
        )
    )
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quadblf",
            "sweep",
            str(sweep),
            "--out",
            str(out),
            "--backend",
            "cuda",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cuda" in lines[0]
    assert not (out / "chunks").exists()  # refused before anything was written
