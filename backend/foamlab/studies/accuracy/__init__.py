"""The work–precision study of a scene: :mod:`.study` (the runs and their errors),
:mod:`.params` (its parameters), :mod:`.table` (its columns and CSV), :mod:`.page` (its HTML
page)."""

from .page import write_page
from .params import (
    DEFAULT_DTS,
    DEFAULT_REF_TOL,
    DEFAULT_TOLS,
    StudyParams,
    StudyParamsError,
)
from .study import (
    StudyCancelled,
    StudyOutcome,
    accuracy_study,
    comparison_rows,
    prepare_study_scene,
    reference_at,
    relative_errors,
    removal_times,
    run_study,
    study_scene_errors,
)
from .table import COLUMNS, ERROR_COLUMNS, EXTRA_ERROR_COLUMNS, csv_text, read_csv, write_csv

__all__ = ["COLUMNS", "DEFAULT_DTS", "DEFAULT_REF_TOL", "DEFAULT_TOLS", "ERROR_COLUMNS",
           "EXTRA_ERROR_COLUMNS", "StudyCancelled", "StudyOutcome", "StudyParams",
           "StudyParamsError", "accuracy_study", "comparison_rows", "csv_text",
           "prepare_study_scene", "read_csv", "reference_at", "relative_errors",
           "removal_times", "run_study", "study_scene_errors", "write_csv", "write_page"]
