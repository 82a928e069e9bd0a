"""Reading a run folder into memory for the analysis: :class:`RunData` and :func:`load_run`.

A run folder is what ``foamlab run --out DIR`` writes (docs/model.md, §6): ``scene.json``,
``series.csv``, ``summary.json``, ``radius_pdf.json`` (if asked), ``gstar.json`` (if probed)
and ``snapshots/snapshot_KKKK.npz``. A job's stored results and every point folder of
``foamlab sweep --out`` have the same form. Pure numpy: nothing here imports the engine or
the service.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.rundir import RunFolder, RunFolderError

__all__ = ["RunData", "RunFolderError", "load_run", "scene_value"]


@dataclass
class RunData:
    """One run in memory.

    ``series``: column -> float array (the columns of ``series.csv``); ``scene``: the scene
    JSON; ``summary``: ``summary.json`` (``{}`` if absent); ``gstar``: the G* records of
    ``gstar.json`` (``[]`` if none); ``radius_pdf``: the entries of ``radius_pdf.json``
    (``{"t", "t_star", "edges", "density"}`` each) or ``None``; ``snapshots``: per snapshot
    ``{"t", "t_star", "radii"}`` (radii only: the analysis needs no positions), in index
    order."""

    path: Path | None
    scene: dict
    series: dict[str, np.ndarray]
    summary: dict = field(default_factory=dict)
    gstar: list[dict] = field(default_factory=list)
    radius_pdf: list[dict] | None = None
    snapshots: list[dict] = field(default_factory=list)

    @property
    def dim(self) -> int:
        return int(self.scene.get("dim") or 2)

    @property
    def name(self) -> str:
        return str(self.scene.get("name") or (self.path.name if self.path else "run"))

    @property
    def epsilon(self) -> float | None:
        eps = (self.scene.get("physics") or {}).get("epsilon")
        return float(eps) if isinstance(eps, int | float) and not isinstance(eps, bool) \
            else None


def _snapshot(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        radii = np.asarray(z["radii"], dtype=np.float64)
        t = float(z["t"]) if "t" in z.files else math.nan
        ts = float(z["t_star"]) if "t_star" in z.files else math.nan
    return {"t": t, "t_star": ts, "radii": radii}


def load_run(path) -> RunData:
    """Read the run folder at ``path``; :class:`~foamlab.io.rundir.RunFolderError` (a
    ``ValueError``) with the reason when it is not one (no folder, no ``series.csv``, a JSON
    file that does not parse, a snapshot that does not load)."""
    folder = RunFolder(Path(path))
    series = folder.series()
    snaps = []
    for p in folder.snapshot_files():
        try:
            snaps.append(_snapshot(p))
        except (OSError, ValueError, KeyError) as exc:
            raise RunFolderError(f"{p}: not a readable snapshot ({exc})") from None
    pdfs = folder.radius_pdfs()
    return RunData(path=folder.path, scene=folder.scene(), series=series,
                   summary=folder.summary(), gstar=list(folder.gstar()),
                   radius_pdf=list(pdfs) if pdfs else None, snapshots=snaps)


def scene_value(scene: dict, dotted: str):
    """The value of a dotted scene field (``phi``, ``physics.epsilon``,
    ``stages[2].until.t_star``); ``None`` if the scene lacks it."""
    cur = scene
    for part in dotted.split("."):
        name, _, rest = part.partition("[")
        if name:
            if not isinstance(cur, dict) or name not in cur:
                return None
            cur = cur[name]
        while rest:
            idx, _, rest = rest.partition("]")
            rest = rest.lstrip("[")
            try:
                cur = cur[int(idx)]
            except (ValueError, IndexError, TypeError, KeyError):
                return None
    return cur


def as_run(run_or_path) -> RunData:
    return run_or_path if isinstance(run_or_path, RunData) else load_run(run_or_path)
