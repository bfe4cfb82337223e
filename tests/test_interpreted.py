"""The compiled kernels and the same code run by the Python interpreter agree.

``NUMBA_DISABLE_JIT=1`` turns every kernel into the plain Python function it
was written as (the interpreted baseline); this must give the compiled results.
Numba reads the variable at import, so the interpreted runs happen in a
subprocess. To keep the test short they use 4 s of the paper scenario (the
t = 3 s reference jump included) instead of 30 s, for every controller, plus a
two-run batch whose online metrics are compared as well.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from quadblf import BLF, Adaptive, Backstepping, SimSettings, simulate
from quadblf.control import MAMBO_LIMITS_GAINS
from quadblf.model.dynamics import PlantSettings
from quadblf.sim.batch import Run, simulate_batch

CONTROLLERS = {
    "backstepping": "Backstepping()",
    "adaptive_mambo_gains": "Adaptive(gains=MAMBO_LIMITS_GAINS)",
    "adaptive_paper_gains": "Adaptive(gains='paper')",
    "blf": "BLF(gains='paper')",
}
FIELDS = ("t", "x", "reference", "u", "u_applied", "rotor_speeds", "controller_states")

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import numba
    assert numba.config.DISABLE_JIT
    from quadblf import BLF, Adaptive, Backstepping, SimSettings, simulate
    from quadblf.sim.batch import Run, simulate_batch
    from quadblf.control import MAMBO_LIMITS_GAINS
    from quadblf.model.dynamics import PlantSettings
    out, meta = {}, {}
    settings = SimSettings(duration=4.0)
    for name, expr in json.loads(sys.argv[2]).items():
        r = simulate(eval(expr), settings=settings)
        for f in json.loads(sys.argv[3]):
            out[f"{name}.{f}"] = getattr(r, f)
        for k, v in r.diagnostics.items():
            out[f"{name}.diag.{k}"] = v
        meta[name] = [r.status.value, r.message]
    b = simulate_batch(
        [Run(Backstepping()), Run(BLF(gains='paper'), plant=PlantSettings(rotor_saturation=True))],
        settings=settings, threads=1,
    )
    out["batch.values"] = b.values
    np.savez(sys.argv[1], **out)
    print(json.dumps(meta))
    """
)


@pytest.fixture(scope="module")
def interpreted(tmp_path_factory):
    path = tmp_path_factory.mktemp("interp") / "runs.npz"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(path), json.dumps(CONTROLLERS), json.dumps(FIELDS)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return np.load(path), json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_compiled_equals_interpreted(interpreted, name):
    arrays, meta = interpreted
    namespace = {
        "Backstepping": Backstepping,
        "Adaptive": Adaptive,
        "BLF": BLF,
        "MAMBO_LIMITS_GAINS": MAMBO_LIMITS_GAINS,
    }
    r = simulate(eval(CONTROLLERS[name], namespace), settings=SimSettings(duration=4.0))
    assert [r.status.value, r.message] == meta[name]
    for f in FIELDS:
        np.testing.assert_allclose(
            getattr(r, f), arrays[f"{name}.{f}"], rtol=1e-9, atol=0, err_msg=f
        )
    for k, v in r.diagnostics.items():
        np.testing.assert_allclose(v, arrays[f"{name}.diag.{k}"], rtol=1e-9, atol=0, err_msg=k)


def test_compiled_batch_metrics_equal_interpreted(interpreted):
    arrays, _ = interpreted
    b = simulate_batch(
        [Run(Backstepping()), Run(BLF(gains="paper"), plant=PlantSettings(rotor_saturation=True))],
        settings=SimSettings(duration=4.0),
    )
    assert b.status[1] == "barrier_left"  # one run ends early: both code paths are covered
    np.testing.assert_allclose(b.values, arrays["batch.values"], rtol=1e-9, atol=0)
