"""What a worker runs for each job kind (the ``runner`` of :data:`.kinds.KINDS`).

A runner takes a :class:`~.worker.Task`, hands each frame as ``("frame", kind, data)`` to
``emit`` and ends with exactly one ``("end", error_text_or_None)``; ``should_stop`` is polled
for a cancel. Runners never touch the database or the web process.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .worker import Task

Emit = Callable[[tuple], None]
ShouldStop = Callable[[], bool] | None


def error_text(exc: BaseException) -> str:
    """``Type: message (at file.py:line)`` of the innermost frame: the job's error text."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"


def run_scene(task: Task, emit: Emit, should_stop: ShouldStop = None) -> None:
    """A scene run through :func:`foamlab.runner.stream` (resumed from ``task.resume``)."""
    from foamlab.runner import stream

    frames = 0
    try:
        for fr in stream(task.scene, should_stop=should_stop,
                         checkpoint_every=task.checkpoint_every, resume=task.resume):
            frames += 1
            emit(("frame", fr.kind, fr.data))
    except Exception as exc:  # noqa: BLE001 - reported as the job's error text
        prefix = "cannot resume from the checkpoint: " if task.resume and not frames else ""
        emit(("end", prefix + error_text(exc)))
        return
    emit(("end", None))


def run_study(task: Task, emit: Emit, should_stop: ShouldStop = None) -> None:
    """An accuracy study (:func:`foamlab.studies.accuracy.accuracy_study`); frames
    ``progress`` (``progress`` 0..1 over the whole study, ``done``/``total`` runs, ``label``
    of the running one, its ``run_progress``, ``t_star``, ``N``, ``wall_s``), ``accuracy``
    per finished run (``{"index", "row"}``) and ``done`` (the study's summary); cancellation
    reaches every step of every run through ``should_stop``."""
    from foamlab.provenance import provenance
    from foamlab.studies.accuracy import StudyCancelled, accuracy_study

    p = dict(task.params or {})
    t0 = time.perf_counter()
    state = {"done": 0, "total": 0, "label": "preparing", "rows": 0}

    def frame(kind: str, data: dict) -> None:
        emit(("frame", kind, data))

    def progress(d: dict) -> None:
        state.update(done=d["done"], total=d["total"], label=d["label"])
        frac = d["done"] / d["total"] if d["total"] else 0.0
        frame("progress", {"progress": frac, "done": d["done"], "total": d["total"],
                           "label": d["label"], "run_progress": 0.0,
                           "wall_s": time.perf_counter() - t0})

    def run_progress(d: dict) -> None:
        total = state["total"] or 1
        rp = min(1.0, max(0.0, float(d.get("progress", 0.0))))
        frame("progress", {"progress": min(1.0, (state["done"] + rp) / total),
                           "done": state["done"], "total": state["total"],
                           "label": state["label"], "run_progress": rp,
                           "t_star": d.get("t_star"), "N": d.get("N"),
                           "wall_s": time.perf_counter() - t0})

    def on_row(index: int, row: dict) -> None:
        state["rows"] += 1
        frame("accuracy", {"index": index, "row": row})

    summary = {"kind": "accuracy", "params": p}
    frame("progress", {"progress": 0.0, "done": 0, "total": 0, "run_progress": 0.0,
                       "label": "preparing (shared stages, warm-up)", "wall_s": 0.0})
    try:
        rows = accuracy_study(task.scene, p.get("tols", ()), p.get("dts", ()),
                              p.get("ref_tol"), p.get("epsilons"), progress,
                              prepare=p.get("prepare", "shared"),
                              epsilon_reference=p.get("epsilon_reference", "quasistatic"),
                              should_stop=should_stop,
                              on_row=on_row, run_progress=run_progress)
    except StudyCancelled:
        summary.update(ok=False, stop_reason="cancelled", message="cancelled by request",
                       rows=state["rows"], wall_s=time.perf_counter() - t0,
                       provenance=provenance())
        frame("done", summary)
        emit(("end", None))
        return
    except Exception as exc:  # noqa: BLE001 - reported as the job's error text
        emit(("end", error_text(exc)))
        return
    failed = [r for r in rows if not r["ok"]]
    summary.update(ok=True, stop_reason="completed", rows=len(rows),
                   failed_runs=len(failed), wall_s=time.perf_counter() - t0,
                   message=(f"{len(failed)} of {len(rows)} runs failed (see their notes)"
                            if failed else None), provenance=provenance())
    frame("done", summary)
    emit(("end", None))
