"""The run folder format shared by the CLI and the service's archive (SPEC §6).

``series.csv`` (SPEC §2 columns, first row t = 0), ``summary.json``, ``gstar.json`` (if
probed), ``scene.json``, ``snapshots/snapshot_KKKK.npz`` and ``radius_pdf.json`` (if asked).
Rows are appended and flushed as they arrive, so an interrupted run keeps what it produced.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..engine.observables import SERIES_COLUMNS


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
        (self.out / "snapshots").mkdir(exist_ok=True)
        (self.out / "scene.json").write_text(dumps(scene_json, indent=2))
        self._csv = open(self.out / "series.csv", "w", newline="")  # noqa: SIM115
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
            np.savez_compressed(self.out / "snapshots" / f"snapshot_{d['index']:04d}.npz",
                                **arrays)
            if "radius_pdf" in d:
                self.pdfs.append({"t": d["t"], "t_star": d["t_star"], **d["radius_pdf"]})
        elif kind == "gstar":
            self.spectra.append(d)
            (self.out / "gstar.json").write_text(dumps(self.spectra, indent=1))
        elif kind == "done":
            self.finish(d)

    def finish(self, summary: dict) -> None:
        self._csv.close()
        if self.pdfs:
            (self.out / "radius_pdf.json").write_text(dumps(self.pdfs))
        (self.out / "summary.json").write_text(dumps(summary, indent=2))


def read_series_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {c: np.array([float(r[c]) for r in rows]) for c in SERIES_COLUMNS}
