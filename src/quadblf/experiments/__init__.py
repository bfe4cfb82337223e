"""Experiments built on the simulator: the paper's comparison study (``quadblf reproduce``)."""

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
