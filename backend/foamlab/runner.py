"""The Python API: ``foamlab.run(scene) -> Result`` and ``foamlab.stream(scene)``.

A scene is a dict, JSON text or :class:`foamlab.scene.Scene`; it is validated first
(:class:`foamlab.scene.SceneError` names the bad field).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .engine.observables import SERIES_COLUMNS
from .engine.parallel import use_threads
from .engine.simulation import Frame, Simulation
from .provenance import provenance
from .scene import Scene, load_scene


@dataclass
class Result:
    """A finished run: ``series`` (column name -> array, docs/model.md §2 names), ``snapshots``
    (dicts
    with ``positions`` [n, dim], ``radii`` [n], ``ids``, ``box``, ``tilt``, ``t``, ``t_star``),
    ``gstar`` (spectra as in gstar.json), ``summary`` (summary.json)."""

    scene: Scene
    series: dict[str, np.ndarray]
    snapshots: list[dict] = field(default_factory=list)
    gstar: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def rows(self) -> list[dict]:
        n = len(self.series["t"])
        return [{c: self.series[c][i].item() for c in SERIES_COLUMNS} for i in range(n)]


def stream(scene, *, should_stop: Callable[[], bool] | None = None,
           checkpoint_every: float | None = None, resume: bytes | None = None,
           chunk_seconds: float = 0.25) -> Iterator[Frame]:
    """Run ``scene`` and yield :class:`Frame` objects as they are produced.

    ``should_stop`` is polled between chunks of about ``chunk_seconds`` of work (the run then
    ends with stop_reason "cancelled"); ``checkpoint_every`` (seconds of wall time) adds
    "checkpoint" frames whose ``blob`` continues the run bit-identically via ``resume``.
    The final "done" frame carries the summary, with provenance.
    """
    sc = load_scene(scene)
    with use_threads(sc.resources.threads):  # the speed only: results do not depend on it
        sim = Simulation(sc, resume=resume)
        t0 = time.time()
        for fr in sim.frames(should_stop=should_stop, checkpoint_every=checkpoint_every,
                             chunk_seconds=chunk_seconds):
            if fr.kind == "done":
                fr.data.update({"scene_name": sc.name, "seed": sc.seed, "started_unix": t0,
                                "provenance": provenance()})
            yield fr


def run(scene, *, progress: Callable[[dict], None] | None = None, **kwargs) -> Result:
    """Run ``scene`` to the end and return its :class:`Result` (``progress`` gets progress
    frame data)."""
    sc = load_scene(scene)
    rows, snaps, spectra, summary = [], [], [], {}
    for fr in stream(sc, **kwargs):
        if fr.kind == "series":
            rows.append(fr.data["row"])
        elif fr.kind == "snapshot":
            snaps.append(fr.data)
        elif fr.kind == "gstar":
            spectra.append(fr.data)
        elif fr.kind == "progress" and progress is not None:
            progress(fr.data)
        elif fr.kind == "done":
            summary = fr.data
    series = {c: np.array([r[c] for r in rows]) for c in SERIES_COLUMNS}
    return Result(sc, series, snaps, spectra, summary)
