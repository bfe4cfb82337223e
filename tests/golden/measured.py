"""Measured values that tests compare against, in one labelled place (issue 18, item 4).

Each entry of ``measured.json`` is a number that comes from a run of this code,
not from theory: its ``value``, the ``source`` (what was run), and the test that
reads it. They are regression anchors: a change means the physics or the
numerics changed, and must be explained before the file is regenerated.
Values the tests derive from theory (closed-form offsets, V' = -sum k e^2,
scipy's rotation) are *not* here: they are computed in the tests.

Regenerate (only when a change of results is intended and explained)::

    PYTHONPATH=src python -m tests.golden.measured > tests/golden/measured.json

(run from the repository root). ``tests/golden/controllers.py`` holds the
controllers' bit-for-bit digests and is separate.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

PATH = Path(__file__).with_name("measured.json")


def _batch_blf_barrier_event_time() -> float:
    from quadblf.sim.batch import simulate_batch
    from tests.test_batch import RUNS, SHORT

    out = simulate_batch(RUNS, settings=SHORT)
    return float(out.event_time[6])


@functools.lru_cache(maxsize=1)
def _paper_run():
    from quadblf.control import Backstepping
    from quadblf.references import PaperTrajectory
    from quadblf.sim.single import simulate

    return simulate(Backstepping(), PaperTrajectory())


def _paper_rmse(axis: str) -> float:
    from quadblf.results.metrics import rmse

    return float(rmse(_paper_run())[axis])


def _paper_tail(axis: str) -> float:
    import numpy as np

    r = _paper_run()
    return float(np.max(np.abs(r.tracking_error(axis)[r.t >= 25.0])))


def _paper_convergence() -> float:
    from quadblf.results.metrics import convergence_time

    ct = convergence_time(_paper_run(), tol=0.05)
    assert ct is not None
    return float(ct)


def _rigid_vs_paper_x() -> float:
    from tests.test_simulation import rigid_vs_paper

    return rigid_vs_paper(1.0)["x"]


def _mismatch(which: str, axis: str) -> float:
    from tests.test_adaptive import mismatch_runs_, steady

    _, ad, bs = mismatch_runs_()
    return steady({"ad": ad, "bs": bs}[which], axis)


# how far a recorded value may move before the test fails, and why that far
DETERMINISTIC = (
    1e-9,
    "the run is deterministic (bit for bit on one platform: tests/golden/controllers.json); "
    "moving the start by 1e-12 rad moved these RMSEs by <= 7e-14 relative, so 1e-9 leaves "
    "10^4 times that for another platform's libm, and catches any change of the physics",
)
TINY_ERROR = (
    1e-5,
    "an error of ~1e-11 m on a position of ~1 m: round-off (1e-16 m) is ~1e-5 of it",
)
SAMPLE_TIME = (1e-9, "a sample time on the 1 ms grid: the same sample, or a change of results")

ENTRIES = {
    "batch_blf_saturated_barrier_time": (
        _batch_blf_barrier_event_time,
        "time (s) at which BLF with paper gains on the saturated Mambo leaves its pitch "
        "barrier after the t = 3 s jump: run 6 of tests/test_batch.py RUNS, 4 s at 1 ms",
        "tests/test_batch.py::test_metric_arrays_and_dataframe, "
        "tests/test_blf.py::test_barrier_left_status_under_rotor_saturation (30 s run)",
        SAMPLE_TIME,
    ),
    **{
        f"paper_backstepping_rmse_{axis}": (
            lambda axis=axis: _paper_rmse(axis),
            f"RMSE of {axis} (m or rad), classical backstepping, paper scenario, 30 s at 1 ms "
            "(docs/reproduction.md, Table II)",
            "tests/test_simulation.py::test_paper_scenario_completes_and_tracks",
            DETERMINISTIC,
        )
        for axis in ("x", "y", "z", "phi", "theta", "psi")
    },
    **{
        f"paper_backstepping_tail_max_{axis}": (
            lambda axis=axis: _paper_tail(axis),
            f"max |{axis} error| (m) over t >= 25 s, classical backstepping, paper scenario",
            "tests/test_simulation.py::test_paper_scenario_completes_and_tracks",
            TINY_ERROR if axis == "z" else DETERMINISTIC,
        )
        for axis in ("x", "y", "z")
    },
    "paper_backstepping_convergence_time": (
        _paper_convergence,
        "convergence_time(tol=0.05) (s), classical backstepping, paper scenario",
        "tests/test_simulation.py::test_paper_scenario_completes_and_tracks",
        SAMPLE_TIME,
    ),
    "rigid_body_vs_paper_plant_max_x": (
        _rigid_vs_paper_x,
        "max |x_rigid_body - x_paper_plant| (m), classical backstepping, paper scenario, 30 s",
        "tests/test_simulation.py::test_rigid_body_plant_close_to_paper_model",
        DETERMINISTIC,
    ),
    **{
        f"mismatch_{which}_steady_{axis}": (
            lambda which=which, axis=axis: _mismatch(which, axis),
            f"max |{axis} error| (m) over t >= 20 s, "
            f"{'adaptive (MAMBO_LIMITS_GAINS)' if which == 'ad' else 'classical backstepping'} "
            "on a Mambo with m +30 %, Ix +20 %, Iy -20 %, Iz +20 %, nominal Table I, paper "
            "scenario, 30 s",
            "tests/test_adaptive.py::test_adaptive_beats_classical_with_the_same_wrong_model",
            TINY_ERROR if axis == "z" else DETERMINISTIC,
        )
        for which, axis in (("ad", "x"), ("bs", "x"), ("ad", "z"))
    },
}


def load() -> dict[str, float]:
    """Entry name -> value, as recorded."""
    data = json.loads(PATH.read_text(encoding="utf-8"))
    return {k: float(v["value"]) for k, v in data.items()}


def rtol(name: str) -> float:
    """The relative tolerance recorded with an entry (its reason is in ``measured.json``)."""
    data = json.loads(PATH.read_text(encoding="utf-8"))
    return float(data[name]["rtol"])


def main() -> None:
    data = {
        name: {
            "value": repr(fn()),
            "source": source,
            "used_by": used_by,
            "rtol": repr(tol[0]),
            "rtol_why": tol[1],
        }
        for name, (fn, source, used_by, tol) in ENTRIES.items()
    }
    json.dump(data, sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
