"""Experiments built on the simulator: the paper's comparison study (``quadblf reproduce``).

:mod:`.paper` runs the study and judges the paper's claims, :mod:`.report` draws
its figures, tables and ``report.html``, :mod:`.columns` names the tables'
columns. May import: everything below the CLI (the simulators, results, sweeps,
figures); only the CLI imports it.
"""

from .paper import VARIANTS, StudyRun, evaluate_claims, load_study, run_study, study_runs, table_ii
from .report import DrawingWorkers, build_outputs

__all__ = [
    "VARIANTS",
    "StudyRun",
    "build_outputs",
    "DrawingWorkers",
    "evaluate_claims",
    "load_study",
    "run_study",
    "study_runs",
    "table_ii",
]
