"""``quadblf tune``: controller gains found by optimisation on a scenario set.

* :mod:`~quadblf.tune.spec` — the tune file (controllers, searched gains and
  bounds, objective, scenarios, held-out validation), validated.
* :mod:`~quadblf.tune.objective` — candidates simulated in one batch call and
  ranked lexicographically (infeasible runs first, then the score).
* :mod:`~quadblf.tune.run` — CMA-ES / differential evolution generation loops,
  checkpoints, ``--resume``, Dask.
* :mod:`~quadblf.tune.outputs` — preset files, history, figures, validation.

``docs/tuning.md`` explains it all.
"""

from .objective import candidate_value, evaluate_controllers, feasible, run_scores
from .run import Evaluator, TuneResult, check_resumable, run_tune, tune_controller
from .spec import ControllerSearch, Objective, TuneSpec, load_tune, parse_tune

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
