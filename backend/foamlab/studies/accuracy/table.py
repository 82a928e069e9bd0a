"""The rows of a study as a table: the columns of ``accuracy.csv`` and its one writer and
reader (``foamlab accuracy`` writes the file, ``GET /api/jobs/{id}/accuracy?format=csv``
serves the same text, the dashboard reads it back).

Cells: numbers as Python writes them (``repr``), booleans ``True``/``False``, missing values
empty, except the error columns, where a missing value (a NaN that went through JSON as
null) is written ``nan`` as the study computed it.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

ERROR_COLUMNS = ("err_mean_R", "err_N", "err_z")
EXTRA_ERROR_COLUMNS = ("err_mean_R_same_N", "dt_star_removal")
COLUMNS = ("method", "tol", "dt", "epsilon", "role", "wall_s", "steps", "rejected",
           "evaluations", "n_final", "t_star_end", "grid_points", "stop_reason", "ok",
           *ERROR_COLUMNS, *EXTRA_ERROR_COLUMNS, "note")
FLOAT_COLUMNS = ("tol", "dt", "epsilon", "wall_s", "t_star_end", *ERROR_COLUMNS,
                 *EXTRA_ERROR_COLUMNS)
INT_COLUMNS = ("steps", "rejected", "evaluations", "n_final", "grid_points")
_NAN_WHEN_MISSING = frozenset(ERROR_COLUMNS + EXTRA_ERROR_COLUMNS)


def _cell(column: str, value):
    if value is None:
        return "nan" if column in _NAN_WHEN_MISSING else ""
    return value


def csv_text(rows: list[dict]) -> str:
    """The rows as CSV text (header :data:`COLUMNS`, ``\\r\\n`` line ends)."""
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=list(COLUMNS), lineterminator="\r\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: _cell(c, r.get(c)) for c in COLUMNS})
    return out.getvalue()


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(csv_text(rows))


def _typed(column: str, text: str):
    if column in FLOAT_COLUMNS:
        return float(text) if text != "" else None
    if column in INT_COLUMNS:
        return int(text) if text != "" else None
    if column == "ok":
        return text == "True"
    return text


def read_csv(path: Path) -> list[dict]:
    """The rows of an ``accuracy.csv`` with their types (floats, ints, ``ok`` as bool; empty
    cells None; the error columns NaN where the study had none)."""
    from ...io.rundir import read_csv_rows

    rows = []
    for raw in read_csv_rows(path):
        row = {c: _typed(c, raw.get(c, "")) for c in COLUMNS}
        for c in _NAN_WHEN_MISSING:
            if row[c] is None:
                row[c] = math.nan
        rows.append(row)
    return rows
