"""accuracy.csv: one writer for the CLI and the lab, and its reader (a round trip keeps every
value, NaN errors included)."""

import math

from foamlab.studies.accuracy import COLUMNS, csv_text, read_csv, write_csv

ROWS = [
    {"method": "pc2", "tol": 1e-9, "dt": None, "epsilon": 0.05, "role": "reference",
     "wall_s": 0.1234, "steps": 812, "rejected": 3, "evaluations": 2450, "n_final": 39,
     "t_star_end": 1.2345678901234567, "grid_points": 13, "stop_reason": "n_below", "ok": True,
     "err_mean_R": 0.0, "err_N": 0.0, "err_z": 0.0, "err_mean_R_same_N": 0.0,
     "dt_star_removal": 0.0, "note": "state observed after every step"},
    {"method": "euler", "tol": None, "dt": 50.0, "epsilon": 0.05, "role": "dt",
     "wall_s": 0.01, "steps": 2, "rejected": 0, "evaluations": None, "n_final": 40,
     "t_star_end": 0.1, "grid_points": None, "stop_reason": "unstable", "ok": False,
     "err_mean_R": math.nan, "err_N": math.nan, "err_z": math.nan,
     "err_mean_R_same_N": math.nan, "dt_star_removal": math.nan,
     "note": "UnstableStep: euler dt, \"quoted\", with a comma"},
]


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def test_round_trip_keeps_every_value(tmp_path):
    p = tmp_path / "accuracy.csv"
    write_csv(ROWS, p)
    back = read_csv(p)
    assert len(back) == len(ROWS)
    for orig, got in zip(ROWS, back, strict=True):
        assert list(got) == list(COLUMNS)
        for c in COLUMNS:
            assert same(orig[c], got[c]), (c, orig[c], got[c])


def test_lab_rows_with_null_errors_give_the_same_file(tmp_path):
    """Rows that went through JSON (NaN as null) are written as the study wrote them."""
    as_json = [{k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in r.items()} for r in ROWS]
    p = tmp_path / "a.csv"
    write_csv(ROWS, p)
    assert csv_text(as_json).encode() == p.read_bytes()
    assert csv_text(ROWS).splitlines()[0].split(",") == list(COLUMNS)
