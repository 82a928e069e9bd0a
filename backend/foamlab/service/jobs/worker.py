"""What a worker runs, whatever executes it (a local process now, a Dask worker later).

:func:`run_task` runs one :class:`Task` through :func:`foamlab.runner.stream` and hands each
frame, as a plain message, to ``emit``; it never touches the database or the web process.
Messages: ``("frame", kind, data)`` for engine frames (numpy arrays in snapshot data,
``bytes`` in checkpoint data), then exactly one ``("end", error_text_or_None)``.
An accuracy-study task (``kind="accuracy"``) runs :func:`foamlab.studies.accuracy.accuracy_study`
instead and sends ``progress`` frames, one ``accuracy`` frame per finished run
(``{"index", "row"}``) and a ``done`` frame (the study's summary).
:func:`process_main` is the loop of a local worker process: it warms numba up once, then
takes tasks from its pipe until told to stop; a ``"cancel"`` message on the pipe is picked up
by the engine's ``should_stop`` poll (every ~0.25 s of work).
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Task:
    """One run of a job: its validated scene (JSON dict), an optional checkpoint to resume."""

    job_id: str
    scene: dict
    resume: bytes | None = None
    checkpoint_every: float = 10.0
    attempt: int = 1
    kind: str = "run"  # "run" (a scene) or "accuracy" (a work-precision study)
    params: dict | None = None  # accuracy: tols, dts, ref_tol, epsilons, prepare


def warm_up() -> float:
    """Run a tiny scene touching every kernel (pair list, effects, removal, G*), so the
    numba cache is loaded (or compiled and stored) before real jobs come. Returns seconds."""
    from foamlab.runner import run
    from foamlab.scene.presets import get_preset

    t0 = time.perf_counter()
    s = get_preset("quick")
    s.update(name="warm-up", n=40)
    s["stages"][2]["until"] = {"n_below": 35, "t_star": 0.3}
    s["probes"]["gstar"]["at_t_star"] = [0.1]
    s["probes"]["gstar"]["omega"]["points"] = 4
    s["output"]["snapshots"] = 3
    run(s)
    return time.perf_counter() - t0


def run_task(task: Task, emit: Callable[[tuple], None],
             should_stop: Callable[[], bool] | None = None) -> None:
    """Run ``task``, emitting its frames then one ``("end", error)`` message."""
    if task.kind == "accuracy":
        return run_accuracy_task(task, emit, should_stop)
    from foamlab.runner import stream

    frames = 0
    try:
        for fr in stream(task.scene, should_stop=should_stop,
                         checkpoint_every=task.checkpoint_every, resume=task.resume):
            frames += 1
            emit(("frame", fr.kind, fr.data))
    except Exception as exc:  # noqa: BLE001 - reported as the job's error text
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        prefix = "cannot resume from the checkpoint: " if task.resume and not frames else ""
        emit(("end", f"{prefix}{type(exc).__name__}: {exc}{where}"))
        return
    emit(("end", None))


def run_accuracy_task(task: Task, emit: Callable[[tuple], None],
                      should_stop: Callable[[], bool] | None = None) -> None:
    """Run an accuracy study; frames ``progress`` (``progress`` 0..1 over the whole study,
    ``done``/``total`` runs, ``label`` of the running one, its ``run_progress``, ``t_star``,
    ``N``, ``wall_s``), ``accuracy`` per finished run and ``done``; cancellation reaches
    every step of every run through ``should_stop``."""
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
                              prepare=p.get("prepare", "shared"), should_stop=should_stop,
                              on_row=on_row, run_progress=run_progress)
    except StudyCancelled:
        summary.update(ok=False, stop_reason="cancelled", message="cancelled by request",
                       rows=state["rows"], wall_s=time.perf_counter() - t0,
                       provenance=provenance())
        frame("done", summary)
        emit(("end", None))
        return
    except Exception as exc:  # noqa: BLE001 - reported as the job's error text
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        emit(("end", f"{type(exc).__name__}: {exc}{where}"))
        return
    failed = [r for r in rows if not r["ok"]]
    summary.update(ok=True, stop_reason="completed", rows=len(rows),
                   failed_runs=len(failed), wall_s=time.perf_counter() - t0,
                   message=(f"{len(failed)} of {len(rows)} runs failed (see their notes)"
                            if failed else None), provenance=provenance())
    frame("done", summary)
    emit(("end", None))


def _watch_parent(ppid: int) -> None:
    """Exit when the web process is gone (also after SIGKILL), so no orphan keeps running."""
    while True:
        if os.getppid() != ppid:
            os._exit(3)
        time.sleep(0.3)


def process_main(conn, ppid: int, warm: bool) -> None:
    """Entry point of a local worker process (started with the ``spawn`` method)."""
    threading.Thread(target=_watch_parent, args=(ppid,), daemon=True).start()
    info = {"pid": os.getpid(), "warm_s": None}
    try:
        if warm:
            info["warm_s"] = warm_up()
    except Exception as exc:  # noqa: BLE001 - the worker still runs; report it
        info["warm_error"] = f"{type(exc).__name__}: {exc}"
    conn.send(("ready", info))
    cancelled = False

    def should_stop() -> bool:
        nonlocal cancelled
        while conn.poll():
            msg = conn.recv()
            if msg == "cancel":
                cancelled = True
        return cancelled

    try:
        while True:
            msg = conn.recv()
            if msg == "cancel":
                continue  # a cancel that arrived after its task ended
            if msg == "stop" or msg is None:
                return
            cancelled = False
            run_task(msg, conn.send, should_stop)
    except (EOFError, BrokenPipeError, ConnectionResetError, KeyboardInterrupt):
        return
