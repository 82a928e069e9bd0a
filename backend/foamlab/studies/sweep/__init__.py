"""Parameter sweeps: a base scene plus a grid of values for named scene fields
(:mod:`.grid`: the format, its expansion and validation) and the sweep's table of grid values
and summary numbers (:mod:`.table`: ``sweep.json``, ``sweep.csv``). Used by the lab
(``POST /api/sweeps``) and by ``foamlab sweep``; this package imports neither the engine nor
the service (only the scene schema)."""

from .grid import (
    DEFAULT_MAX_POINTS,
    GridError,
    Point,
    count_points,
    expand,
    expand_scenes,
    max_points_limit,
    point_scene,
)
from .table import (
    SUMMARY_COLUMNS,
    csv_text,
    point_row,
    sweep_columns,
    sweep_document,
    t_star_at_ratio,
)

__all__ = ["DEFAULT_MAX_POINTS", "SUMMARY_COLUMNS", "GridError", "Point", "count_points",
           "csv_text", "expand", "expand_scenes", "max_points_limit", "point_row",
           "point_scene", "sweep_columns", "sweep_document", "t_star_at_ratio"]
