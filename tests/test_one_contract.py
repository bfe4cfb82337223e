"""One contract, every door: the same run from Python, the CLI and the env gives the same numbers.

For each registered controller, built with no arguments (its recommended preset),
the paper scenario (eqs. 48-49 from the origin) and the circle (the CLI's
``--trajectory circle``: ``Circle()``'s defaults, started on the reference), each
flown by ``simulate()``, by ``quadblf simulate`` (its metrics.json) and by a
zero-residual episode of the Gymnasium env, must end with the same status at the
same time and the same RMSE. No door is told where to start: each follows the
start rule ``auto`` (:func:`quadblf.references.start_rule`).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadblf import PaperTrajectory, SimSettings, simulate
from quadblf.cli import main
from quadblf.control import registry
from quadblf.files import to_jsonable
from quadblf.references import Circle

pytest.importorskip("gymnasium")

DURATION = 4.0


SCENARIOS = {"paper": PaperTrajectory, "circle": Circle}
"""The CLI's ``--trajectory`` name and the class whose defaults it flies."""


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", SCENARIOS)
@pytest.mark.parametrize("name", registry.names("compiled"))  # the envs run compiled laws
def test_python_cli_and_env_fly_the_same_run(name, trajectory, tmp_path, capsys):
    cls = registry.get(name)
    settings = SimSettings(duration=DURATION)
    reference = SCENARIOS[trajectory]()
    # Python: the class with no arguments, no x0 (the start rule "auto")
    py = simulate(cls(), reference, settings=settings).metrics()
    assert cls().gains == registry.make(name).gains  # the class's default is the CLI's
    # the CLI with no --gains, no --start
    out = tmp_path / name
    argv = ["simulate", "--controller", name, "--trajectory", trajectory]
    argv += ["--duration", str(DURATION)]
    rc = main([*argv, "--timeseries", "none", "--out", str(out)])
    capsys.readouterr()
    cli = json.loads((out / "metrics.json").read_text())
    assert cli["start"] == ("origin" if trajectory == "paper" else "reference")
    assert rc == (0 if py["status"] == "completed" and py["tracking"] != "diverged" else 3)
    # the env: the same controller as the residual's base, a zero residual, the same rule
    from quadblf.envs import MamboTrackEnv

    env = MamboTrackEnv(
        action="residual",
        controller=cls(),
        reference=reference,
        simulation=settings,
        x0="auto",  # simulate()'s rule (the env's own default starts on the reference)
        x0_spread={},
        terminate_on_barrier=False,
    )
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
        if term or trunc:
            break
    ep = info["metrics"]
    # the same controller, gains included, behind each door
    assert cli["settings"]["controller"] == json.loads(json.dumps(to_jsonable(cls().to_dict())))
    for m in (cli, ep):
        assert m["status"] == py["status"], (name, m["status"], py["status"])
        assert m["t_end"] == pytest.approx(py["t_end"], abs=1e-12)
        for axis, v in py["rmse"].items():
            assert m["rmse"][axis] == pytest.approx(v, rel=1e-9, abs=1e-12), (name, axis)
