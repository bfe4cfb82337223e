"""``quadblf tune``: controller gains found by optimisation on a scenario set.

* :mod:`~quadblf.tune.spec` — the tune file (controllers, searched gains and
  bounds, objective, scenarios, held-out validation), validated.
* :mod:`~quadblf.tune.objective` — candidates simulated in one batch call and
  ranked lexicographically (infeasible runs first, then the score).
* :mod:`~quadblf.tune.run` — CMA-ES / differential evolution generation loops,
  checkpoints, ``--resume``, Dask.
* :mod:`~quadblf.tune.outputs` — preset files, history, figures, validation.

``docs/tuning.md`` explains it all.

May import: the sweeps (its candidates run as sweep batches) and everything below
them; only the CLI imports it.
"""

from importlib import import_module
from typing import Any

# imported on first use (PEP 562): the CLI builds its parser from quadblf.tune.cli
# without paying for the optimisers, sweeps and SciPy's statistics (about 1 s)
_WHERE = {
    "candidate_value": "objective",
    "evaluate_controllers": "objective",
    "feasible": "objective",
    "run_scores": "objective",
    "Evaluator": "run",
    "TuneResult": "run",
    "check_resumable": "run",
    "run_tune": "run",
    "tune_controller": "run",
    "ControllerSearch": "spec",
    "Objective": "spec",
    "TuneSpec": "spec",
    "load_tune": "spec",
    "parse_tune": "spec",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(f"{__name__}.{_WHERE[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])


__all__ = [
    "ControllerSearch",
    "Evaluator",
    "Objective",
    "TuneResult",
    "TuneSpec",
    "candidate_value",
    "check_resumable",
    "evaluate_controllers",
    "feasible",
    "load_tune",
    "parse_tune",
    "run_scores",
    "run_tune",
    "tune_controller",
]
