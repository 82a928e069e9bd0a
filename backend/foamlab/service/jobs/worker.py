"""What a worker runs, whatever executes it (a local process now, a Dask worker later).

:func:`run_task` runs one :class:`Task` with the runner of its kind (:mod:`.kinds`,
:mod:`.runners`) and hands each frame, as a plain message, to ``emit``; it never touches the
database or the web process. Messages: ``("frame", kind, data)`` for engine frames (numpy
arrays in snapshot data, ``bytes`` in checkpoint data), then exactly one
``("end", error_text_or_None)``.
:func:`process_main` is the loop of a local worker process: it warms numba up once, then
takes tasks from its pipe until told to stop (each on its ``threads``:
:func:`limit_threads`); a ``"cancel"`` message on the pipe is picked up
by the engine's ``should_stop`` poll (every ~0.25 s of work).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .kinds import KINDS


@dataclass
class Task:
    """One run of a job: its validated scene (JSON dict), an optional checkpoint to resume."""

    job_id: str
    scene: dict
    resume: bytes | None = None
    checkpoint_every: float = 10.0
    attempt: int = 1
    kind: str = "run"  # a key of kinds.KINDS
    params: dict | None = None  # the kind's parameters (accuracy: tols, dts, ref_tol, ...)
    # the scene's resources.threads: thread slots the task holds (numba, OpenBLAS, OpenMP),
    # set on the worker by :func:`limit_threads`
    threads: int = 1


def scene_threads(scene: dict) -> int:
    """``resources.threads`` of a (validated) scene dict, 1 when absent."""
    res = scene.get("resources") if isinstance(scene, dict) else None
    return int(res.get("threads", 1)) if isinstance(res, dict) else 1


THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def limit_threads(n: int) -> dict:
    """Let the calling thread's job use ``n`` threads: the ``THREAD_ENV`` variables (read by
    numba and the BLAS libraries when they are first loaded: a worker process started with
    them set, as a Dask nanny does, gets them before numba is imported), numba's thread
    count of this thread (``numba.set_num_threads``, within the limit numba started with)
    and the bundled OpenBLAS's, none of them above the machine's cores (OpenBLAS would start
    a thread per count, up to the 64 it is built for, and they all wake on every call).
    Returns what was set."""
    n = max(1, int(n))
    cores = max(1, os.cpu_count() or 1)
    numba_loaded = "numba" in sys.modules
    for k in THREAD_ENV:
        # numba refuses a changed NUMBA_NUM_THREADS once it is loaded: then its call below
        if not (numba_loaded and k == "NUMBA_NUM_THREADS"):
            os.environ[k] = str(min(n, cores))
    out = {"threads": n, "blas": min(n, cores)}
    if numba_loaded:
        import numba

        limit = numba.config.NUMBA_NUM_THREADS
        out["numba"] = min(n, limit)
        numba.set_num_threads(out["numba"])  # also back up after a job that used fewer
    from foamlab.engine.rheology.blas import openblas_thread_controls

    for _, set_threads in openblas_thread_controls():
        set_threads(out["blas"])
    return out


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
    """Run ``task`` with its kind's runner: its frames, then one ``("end", error)``."""
    KINDS[task.kind].runner(task, emit, should_stop)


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
            limit_threads(getattr(msg, "threads", 1))
            run_task(msg, conn.send, should_stop)
    except (EOFError, BrokenPipeError, ConnectionResetError, KeyboardInterrupt):
        return
