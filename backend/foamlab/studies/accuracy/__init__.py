"""The work–precision study of a scene (:mod:`.study`)."""

from .study import (
    COLUMNS,
    DEFAULT_DTS,
    DEFAULT_REF_TOL,
    DEFAULT_TOLS,
    ERROR_COLUMNS,
    EXTRA_ERROR_COLUMNS,
    StudyCancelled,
    accuracy_study,
    comparison_rows,
    figure,
    prepare_study_scene,
    reference_at,
    relative_errors,
    removal_times,
    study_scene_errors,
    write_csv,
    write_figure,
)

__all__ = ["COLUMNS", "DEFAULT_DTS", "DEFAULT_REF_TOL", "DEFAULT_TOLS", "ERROR_COLUMNS",
           "EXTRA_ERROR_COLUMNS", "StudyCancelled", "accuracy_study", "comparison_rows",
           "figure", "prepare_study_scene", "reference_at", "relative_errors", "removal_times",
           "study_scene_errors", "write_csv", "write_figure"]
