"""The run folder format shared by the CLI and the service's archive: its writer
(:class:`RunWriter`) and its reader (:class:`RunFolder`).

``series.csv`` (the series columns of docs/model.md, first row t = 0), ``summary.json``,
``gstar.json`` (if probed), ``scene.json``, ``snapshots/snapshot_KKKK.npz`` and
``radius_pdf.json`` (if asked).
Rows are appended and flushed as they arrive, so an interrupted run keeps what it produced.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..engine.observables import SERIES_COLUMNS

SERIES_CSV = "series.csv"
SUMMARY_JSON = "summary.json"
SCENE_JSON = "scene.json"
GSTAR_JSON = "gstar.json"
RADIUS_PDF_JSON = "radius_pdf.json"
SNAPSHOTS = "snapshots"
REPORT_HTML = "report.html"  # written by ``foamlab report DIR``
# every file of a run folder foamlab writes (``snapshots/snapshot_KKKK.npz`` besides)
RUN_FILES = (SCENE_JSON, SERIES_CSV, SUMMARY_JSON, GSTAR_JSON, RADIUS_PDF_JSON, REPORT_HTML)


def run_folder_files(out: Path) -> list[Path]:
    """The files in ``out`` that a run (or its report) wrote: :data:`RUN_FILES` and the
    snapshot files, those that exist."""
    out = Path(out)
    found = [out / n for n in RUN_FILES if (out / n).is_file()]
    snaps = out / SNAPSHOTS
    if snaps.is_dir():
        found += sorted(p for p in snaps.glob("snapshot_*.npz") if p.is_file())
    return found


def clear_run_folder(out: Path) -> list[Path]:
    """Remove what :func:`run_folder_files` lists (and ``snapshots/`` when that leaves it
    empty); anything else in ``out`` is kept. Returns the removed files."""
    out = Path(out)
    removed = run_folder_files(out)
    for p in removed:
        p.unlink()
    snaps = out / SNAPSHOTS
    if snaps.is_dir() and not any(snaps.iterdir()):
        snaps.rmdir()
    return removed


def snapshot_name(index: int) -> str:
    return f"snapshot_{index:04d}.npz"


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def dumps(obj, **kw) -> str:
    return json.dumps(_jsonable(obj), **kw)


def format_value(v) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


class RunWriter:
    """Writes frames of a run into a folder as they come."""

    def __init__(self, out: Path, scene_json: dict):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / SNAPSHOTS).mkdir(exist_ok=True)
        (self.out / SCENE_JSON).write_text(dumps(scene_json, indent=2))
        self._csv = open(self.out / SERIES_CSV, "w", newline="")  # noqa: SIM115
        self._w = csv.writer(self._csv)
        self._w.writerow(SERIES_COLUMNS)
        self.spectra: list[dict] = []
        self.pdfs: list[dict] = []

    def add(self, frame) -> None:
        kind, d = frame.kind, frame.data
        if kind == "series":
            self._w.writerow([format_value(d["row"][c]) for c in SERIES_COLUMNS])
            self._csv.flush()
        elif kind == "snapshot":
            arrays = {k: np.asarray(v) for k, v in d.items() if k != "radius_pdf"}
            np.savez_compressed(self.out / SNAPSHOTS / snapshot_name(d["index"]), **arrays)
            if "radius_pdf" in d:
                self.pdfs.append({"t": d["t"], "t_star": d["t_star"], **d["radius_pdf"]})
        elif kind == "gstar":
            self.spectra.append(d)
            (self.out / GSTAR_JSON).write_text(dumps(self.spectra, indent=1))
        elif kind == "done":
            self.finish(d)

    def finish(self, summary: dict) -> None:
        self._csv.close()
        if self.pdfs:
            (self.out / RADIUS_PDF_JSON).write_text(dumps(self.pdfs))
        (self.out / SUMMARY_JSON).write_text(dumps(summary, indent=2))


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file with a header row, as text cells (the one CSV reader of run
    folders and of study tables)."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _number(text: str | None) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def read_series_csv(path: Path) -> dict[str, np.ndarray]:
    """Every column of a ``series.csv`` as a float array (NaN where a cell is not a number);
    ``{}`` for a file without rows."""
    rows = read_csv_rows(path)
    if not rows:
        return {}
    return {c: np.array([_number(r[c]) for r in rows]) for c in rows[0]}


class RunFolderError(ValueError):
    """A folder that is not a readable run folder (the message says why)."""


class RunFolder:
    """Reads a run folder written by :class:`RunWriter` (``foamlab run --out DIR``)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise RunFolderError(f"{self.path} is not a folder")
        if not (self.path / SERIES_CSV).is_file():
            raise RunFolderError(f"{self.path} has no {SERIES_CSV}: not a `foamlab run --out` "
                                 "folder")

    def _json(self, name: str, default):
        p = self.path / name
        if not p.is_file():
            return default
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise RunFolderError(f"{p}: not valid JSON ({exc.msg})") from None

    def series(self) -> dict[str, np.ndarray]:
        return read_series_csv(self.path / SERIES_CSV)

    def scene(self) -> dict:
        return self._json(SCENE_JSON, {})

    def summary(self) -> dict:
        return self._json(SUMMARY_JSON, {})

    def gstar(self) -> list[dict]:
        return self._json(GSTAR_JSON, [])

    def radius_pdfs(self) -> list[dict]:
        return self._json(RADIUS_PDF_JSON, [])

    def snapshot_files(self) -> list[Path]:
        """The snapshot files, in index order."""
        return sorted((self.path / SNAPSHOTS).glob("snapshot_*.npz"))
