"""How many events per second the lab's store sustains, through the real write path
(:class:`~foamlab.service.jobs.recorder.Recorder` -> :class:`~foamlab.service.store.Store`,
one writer thread batching SQLite transactions), and what one job sends at the default
cadence: together, how many jobs can run at once before the store is the bottleneck.

    python -m benchmarks.bench_store_events [--jobs 100] [--events 200] [--quick]

1. ``capacity``: ``--jobs`` job rows; one thread per job hands its recorder ``--events``
   series frames (keyed events, each a stored row: the frames a recorder cannot throttle)
   as fast as it can; events/s = all of them / time until the writer has committed them.
2. ``per_job``: a small real scene run in this process through ``run_task`` -> recorder at
   the default settings (progress every 0.5 s, snapshots every 0.4 s, checkpoints every
   10 s): stored events (and checkpoint/snapshot files) per second of run time.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from foamlab.scene import load_scene
from foamlab.scene.presets import get_preset
from foamlab.service.core.config import Settings
from foamlab.service.jobs.kinds import KINDS
from foamlab.service.jobs.recorder import Recorder, RunState
from foamlab.service.jobs.worker import Task, run_task
from foamlab.service.store import Store
from foamlab.service.store.repo import insert_job, new_job_id


def _store(tmp: Path, **settings) -> tuple[Store, Recorder, Settings]:
    st = Store(tmp)
    st.start()
    s = Settings(data_dir=tmp, **settings)
    return st, Recorder(st, s, service={"executor": "bench"}), s


def _job(store: Store, scene) -> RunState:
    jid = new_job_id()
    store.call(lambda con: insert_job(con, jid, scene, status="running"))
    return RunState(jid, KINDS["run"], scene.dim, set(), 1)


def capacity(jobs: int, events: int) -> dict:
    row = {"t": 1.0, "t_star": 0.1, "N": 1000, "R_mean": 1.0, "z": 4.1, "phi": 0.9,
           "energy": 1e-3, "stress_xy": 0.0}
    with tempfile.TemporaryDirectory() as d:
        store, rec, _ = _store(Path(d))
        scene = load_scene(get_preset("quick"))
        runs = [_job(store, scene) for _ in range(jobs)]

        def feed(run: RunState) -> None:
            for i in range(events):
                rec.frame(run, "series", {"index": i, "row": row})

        threads = [threading.Thread(target=feed, args=(r,)) for r in runs]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        store.flush()
        dt = time.perf_counter() - t0
        n = store.read("SELECT COUNT(*) FROM events")[0][0]
        store.close()
    return {"bench": "store_capacity", "jobs": jobs, "events": n, "wall_s": dt,
            "events_per_s": n / dt}


def per_job(n: int = 400) -> dict:
    s = get_preset("quick")
    s.update(n=n, seed=1, name="bench events")
    s["stages"][2]["until"]["n_below"] = n // 4
    with tempfile.TemporaryDirectory() as d:
        store, rec, settings = _store(Path(d))
        scene = load_scene(s)
        run = _job(store, scene)
        task = Task(job_id=run.job_id, scene=scene.model_dump(mode="json"),
                    checkpoint_every=settings.checkpoint_every)
        counts: dict[str, int] = {}

        def emit(msg):
            if msg[0] == "frame":
                counts[msg[1]] = counts.get(msg[1], 0) + 1
                rec.frame(run, msg[1], msg[2])
            else:
                rec.end(run, msg[1])

        run_task(task, lambda m: None)  # warm (numba cache) first: time the run only
        t0 = time.perf_counter()
        run_task(task, emit)
        store.flush()
        dt = time.perf_counter() - t0
        stored = store.read("SELECT COUNT(*) FROM events")[0][0]
        store.close()
    return {"bench": "events_per_job", "n": n, "run_s": dt, "frames": sum(counts.values()),
            "stored_events": stored, "stored_per_s": stored / dt, "frame_kinds": counts}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_store_events")
    ap.add_argument("--jobs", type=int, default=100)
    ap.add_argument("--events", type=int, default=200)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.jobs, a.events = 10, 50
    rows = [capacity(a.jobs, a.events), per_job(200 if a.quick else 400)]
    cap, job = rows[0]["events_per_s"], rows[1]["stored_per_s"]
    rows.append({"bench": "supported_jobs", "store_events_per_s": cap,
                 "job_events_per_s": job, "concurrent_jobs": cap / job})
    for r in rows:
        print(r, flush=True)
    return rows


if __name__ == "__main__":
    main()
