"""The table of a sweep: one row per point with its grid values and its run's summary numbers,
as ``sweep.csv`` (:func:`csv_text`) and inside ``sweep.json`` (:func:`sweep_document`).

Columns (docs/model.md, "Sweep outputs"): ``index``, ``label``, one column per grid field
(named as in the grid, e.g. ``phi``, ``physics.epsilon``), ``status``, ``run`` (the point's
folder under ``points/`` for ``foamlab sweep``, its job id in the lab), then
:data:`SUMMARY_COLUMNS`. Missing numbers (a point not finished, a threshold never reached)
are ``nan`` in the CSV and ``null`` in JSON.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

# from summary.json
SUMMARY_KEYS = ("stop_reason", "t_star_end", "t_end", "n_initial", "n_final", "removed",
                "wall_s")
# from the last row of the series
FINAL_KEYS = {"final_mean_R_over_R_in": "mean_R_over_R_in", "final_z": "z", "final_phi": "phi",
              "final_pressure": "pressure"}
R_RATIO = 2.0
SUMMARY_COLUMNS = (*SUMMARY_KEYS, *FINAL_KEYS, "t_star_R2")
FIXED_COLUMNS = ("index", "label")
RUN_COLUMNS = ("status", "run")


def _num(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return v if math.isfinite(v) else None


def t_star_at_ratio(rows: list[dict], ratio: float = R_RATIO) -> float | None:
    """The age t* at which ``mean_R_over_R_in`` first reaches ``ratio`` (linear between the
    two series rows around it); None when the series never reaches it."""
    prev = None
    for r in rows:
        x, y = _num(r.get("t_star")), _num(r.get("mean_R_over_R_in"))
        if x is None or y is None:
            continue
        if y >= ratio:
            if prev is None or prev[1] == y:
                return x
            x0, y0 = prev
            return x0 + (ratio - y0) * (x - x0) / (y - y0)
        prev = (x, y)
    return None


def summary_numbers(summary: dict | None, series: list[dict]) -> dict[str, Any]:
    """The :data:`SUMMARY_COLUMNS` of one run from its summary (``summary.json``) and its
    series rows (dicts of the series columns, in order)."""
    s = summary or {}
    out: dict[str, Any] = {k: (s.get(k) if k == "stop_reason" else _num(s.get(k)))
                           for k in SUMMARY_KEYS}
    last = series[-1] if series else {}
    for col, key in FINAL_KEYS.items():
        out[col] = _num(last.get(key))
    out["t_star_R2"] = t_star_at_ratio(series)
    return out


def sweep_columns(fields: list[str]) -> list[str]:
    """The table's columns for a grid whose fields are ``fields`` (in the grid's order)."""
    return [*FIXED_COLUMNS, *fields, *RUN_COLUMNS, *SUMMARY_COLUMNS]


def point_row(index: int, label: str, values: dict, status: str, run: str,
              summary: dict | None, series: list[dict]) -> dict[str, Any]:
    """One row of the table (a dict over :func:`sweep_columns`)."""
    return {"index": index, "label": label, **values, "status": status, "run": run,
            **summary_numbers(summary, series)}


def _cell(v) -> str:
    if v is None:
        return "nan"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "nan"
    if isinstance(v, int | str):
        return str(v)
    return json.dumps(v, separators=(",", ":"))


def csv_text(columns: list[str], rows: list[dict]) -> str:
    """``sweep.csv``: a header and one line per point (floats round-trip exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def sweep_document(base: dict, grid: dict, columns: list[str], rows: list[dict],
                   **extra) -> dict:
    """``sweep.json``: the base scene, the grid, the columns and the rows (``extra``: more
    top-level keys, e.g. the sweep's id and status in the lab)."""
    return {**extra, "base": base, "grid": grid, "columns": columns, "count": len(rows),
            "points": rows}
