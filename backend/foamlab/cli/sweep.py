"""``foamlab sweep BASE.json --grid GRID.json --out DIR``: run every point of a grid on a base
scene and write one run folder per point plus the sweep's table.

Output::

    DIR/points/<index>-<label>/   each point's run folder, as ``foamlab run`` writes it
    DIR/sweep.json                the base scene, the grid and one row per point
    DIR/sweep.csv                 the same rows (columns: docs/model.md, "Sweep outputs")
    DIR/sweep.request.json        the base scene and the grid, written when the sweep starts

``--resume`` continues a sweep that stopped (interrupted, a machine gone): with the same base
and grid (checked against ``sweep.request.json``), the points whose run ended (a
``summary.json``) are kept and the others run again from their start.

Points run in ``--workers`` local processes (default: the machine's cores), or with
``--scheduler tcp://HOST:PORT`` on a Dask cluster: each point runs in a worker through
:func:`run_point_files`, which writes the run folder in a temporary folder there and returns
its files as bytes (workers need no filesystem shared with this machine). A point's run is
the same function of its scene on either path, so the same scene and seed give bit-identical
series.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .common import _fail, read_scene_arg

OWNED = ("sweep.json", "sweep.csv", "sweep.request.json")
REQUEST = "sweep.request.json"  # the base and the grid, written first: what --resume checks


def _run_into(scene: dict, folder: Path) -> dict:
    """Run ``scene`` and write its run folder at ``folder``; returns the summary."""
    from ..io.rundir import RunWriter
    from ..runner import stream

    writer = RunWriter(folder, scene)
    summary: dict = {}
    for fr in stream(scene):
        if fr.kind == "done":
            summary = fr.data
        writer.add(fr)
    return summary


def run_point_files(scene: dict) -> tuple[dict, dict[str, bytes]]:
    """Run one point (a validated scene's JSON) in a temporary folder; returns its summary
    and its run folder's files (relative path -> bytes). Top-level, so Dask and process
    pools can call it by name."""
    with tempfile.TemporaryDirectory(prefix="foamlab-point-") as tmp:
        root = Path(tmp) / "run"
        summary = _run_into(scene, root)
        files = {p.relative_to(root).as_posix(): p.read_bytes()
                 for p in sorted(root.rglob("*")) if p.is_file()}
    return summary, files


def run_point_local(scene: dict, folder: str) -> dict:
    """Run one point into ``folder`` (a local worker process); returns its summary."""
    return _run_into(scene, Path(folder))


def _write_files(folder: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        path = (folder / rel).resolve()
        if not path.is_relative_to(folder.resolve()):  # pragma: no cover - our own names
            raise ValueError(f"a point's file {rel!r} is outside its folder")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _read_grid(path: str):
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"grid file {path!r} not found")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} "
                         f"column {exc.colno})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file") from None


def _claim(out: Path, force: bool) -> str | None:
    if not out.is_dir() or not any(out.iterdir()):
        return None
    if not force:
        names = sorted(p.name for p in out.iterdir())
        resume = ", --resume to continue it" if (out / REQUEST).is_file() else ""
        return (f"--out {str(out)!r} is not empty ({', '.join(names[:5])}); give --force to "
                f"replace the sweep's files (points/, sweep.json, sweep.csv){resume}, or "
                "choose another --out")
    for name in OWNED:
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / "points", ignore_errors=True)
    return None


def _series_rows(folder: Path) -> list[dict]:
    from ..io.rundir import read_series_csv

    path = folder / "series.csv"
    if not path.is_file():
        return []
    cols = read_series_csv(path)
    n = len(next(iter(cols.values()), []))
    return [{c: float(v[i]) for c, v in cols.items()} for i in range(n)]


def cmd_sweep(args) -> int:
    from ..scene import SceneError
    from ..studies.sweep import GridError, expand_scenes

    try:
        base = read_scene_arg(args.scene, args.preset)
        grid = _read_grid(args.grid)
    except ValueError as exc:
        return _fail(str(exc))
    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers must be at least 1 (got {args.workers})")
    if args.scheduler is not None and not args.scheduler.strip():
        return _fail("--scheduler needs an address, e.g. tcp://127.0.0.1:8786")
    try:
        points = expand_scenes(base, grid)
    except GridError as exc:
        for field, msg in exc.errors:
            print(f"foamlab: invalid sweep: {field}: {msg}", file=sys.stderr)
        if exc.total > len(exc.errors):
            print(f"foamlab: ... {exc.total - len(exc.errors)} more", file=sys.stderr)
        return 2
    except SceneError as exc:  # pragma: no cover - expand_scenes names them as GridError
        return _fail(str(exc))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out {args.out!r} exists and is not a folder")
    if args.resume and args.force:
        return _fail("--resume continues the sweep in --out and --force replaces it: give one")
    from ..scene import load_scene

    base_doc = load_scene(base).model_dump(mode="json")  # valid: expand_scenes checked it
    scenes = [(p, s.model_dump(mode="json")) for p, s in points]
    request = {"base": base_doc, "grid": grid}
    created = not out.exists()
    if args.resume:
        refused = _resumable(out, request)
    else:
        refused = _claim(out, args.force)
    if refused:
        return _fail(refused)
    (out / "points").mkdir(parents=True, exist_ok=True)
    if not args.resume:
        (out / REQUEST).write_text(json.dumps(request, indent=1))

    summaries: dict[int, dict] = {}
    errors: dict[int, str] = {}
    say = (lambda *a: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    if args.resume:  # a point with its summary has ended; the others run (again) from scratch
        summaries, left = split_finished(out / "points", scenes)
        say(f"resuming: {len(summaries)} of {len(scenes)} points had ended; "
            f"{len(left)} to run")
    else:
        left = scenes

    def done(p, summary: dict | None, err: str | None) -> None:
        if err is not None:
            errors[p.index] = err
        else:
            summaries[p.index] = summary
        status = "error: " + err if err else summary.get("stop_reason", "?")
        say(f"[{len(summaries) + len(errors)}/{len(scenes)}] {p.folder}: {status}")

    try:
        rc = run_points(left, out, done, workers=args.workers, scheduler=args.scheduler) \
            if left else 0
    except KeyboardInterrupt:
        return _fail("interrupted; finished points are in " + str(out / "points") + "; the "
                     "same command with --resume runs the others", 130)
    if rc and not args.resume:  # the cluster could not be reached: nothing ran
        shutil.rmtree(out / "points", ignore_errors=True)  # empty: leave no folder behind
        (out / REQUEST).unlink(missing_ok=True)
        if created:
            _remove_if_empty(out)
        return rc
    if rc:
        return rc

    rows = write_sweep_table(out, base_doc, grid, scenes, summaries, errors)
    failed = [r for r in rows if r["status"] != "completed"]
    if not args.quiet:
        print(f"sweep: {len(rows)} points, {len(rows) - len(failed)} completed; results in "
              f"{out}")
    return 1 if failed else 0


def _resumable(out: Path, request: dict) -> str | None:
    """Why the sweep in ``out`` cannot be resumed with ``request`` (its base and grid), or
    None."""
    path = out / REQUEST
    if not path.is_file():
        return (f"--resume: {str(out)!r} holds no sweep to resume (no {REQUEST}; a sweep "
                "writes it when it starts)")
    try:
        before = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return f"--resume: {path} cannot be read ({exc})"
    for key in ("base", "grid"):
        if json.dumps(before.get(key), sort_keys=True) != json.dumps(request[key],
                                                                     sort_keys=True):
            return (f"--resume: the {key} differs from the one the sweep in {str(out)!r} "
                    f"started with ({REQUEST}); give the same {key}, or start a new sweep")
    return None


def split_finished(points_dir: Path, scenes) -> tuple[dict[int, dict], list]:
    """({index: summary} of the points of ``scenes`` ((point, scene) pairs) that ended with
    their scene (:func:`finished_point`), [the others]); the others' folders are removed,
    so that they run again from their start."""
    summaries: dict[int, dict] = {}
    left = []
    for p, scene in scenes:
        folder = points_dir / p.folder
        summary = finished_point(folder, scene)
        if summary is not None:
            summaries[p.index] = summary
        else:
            shutil.rmtree(folder, ignore_errors=True)  # an interrupted run: start it again
            left.append((p, scene))
    return summaries, left


def finished_point(folder: Path, scene: dict) -> dict | None:
    """The summary of a finished point at ``folder`` whose scene is ``scene``, else None
    (``foamlab sweep --resume`` and ``foamlab reproduce`` keep such a point).
    The stored scene is read through the current schema first, so a field added since the
    point ran (with its default, which keeps the old behaviour) does not make it run again."""
    from ..scene import load_scene

    try:
        summary = json.loads((folder / "summary.json").read_text())
        done_scene = json.loads((folder / "scene.json").read_text())
    except (OSError, ValueError):
        return None
    want = json.loads(json.dumps(scene))
    if done_scene != want:
        try:
            done_scene = load_scene(done_scene).model_dump(mode="json")
        except ValueError:  # a scene the current schema refuses: not this point
            return None
        if json.loads(json.dumps(done_scene)) != want:
            return None
    return summary if isinstance(summary, dict) else None


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()  # only an empty folder
    except OSError:
        pass


def run_points(scenes, out: Path, done, *, workers: int | None = None,
               scheduler: str | None = None) -> int:
    """Run the points ``scenes`` (``(Point, scene JSON)`` pairs) into ``out/points/<folder>``
    on ``workers`` local processes (default: the machine's cores) or on the Dask cluster at
    ``scheduler``; ``done(point, summary, error)`` is called as each one ends. Returns 0, or
    the exit code of a scheduler that cannot be reached (the message printed)."""
    if scheduler:
        return _run_dask(scheduler, scenes, out, done)
    return _run_local(workers or os.cpu_count() or 1, scenes, out, done)


def write_sweep_table(out: Path, base_doc: dict, grid: dict, scenes, summaries: dict,
                      errors: dict) -> list[dict]:
    """Write ``out/sweep.json`` and ``out/sweep.csv`` for the points ``scenes`` from their
    ``summaries`` and ``errors`` (by point index) and their run folders; returns the rows."""
    from ..studies.sweep import csv_text, point_row, sweep_columns, sweep_document

    fields = list(scenes[0][0].values) if scenes else []
    rows = []
    for p, _ in scenes:
        folder = out / "points" / p.folder
        summary = summaries.get(p.index)
        status = ("failed" if p.index in errors else "completed" if summary and
                  summary.get("ok") else "cancelled" if summary and
                  summary.get("stop_reason") == "cancelled" else "failed")
        rows.append(point_row(p.index, p.label, p.values, status, f"points/{p.folder}",
                              summary, _series_rows(folder)))
    columns = sweep_columns(fields)
    from ..io.rundir import dumps

    (out / "sweep.json").write_text(dumps(sweep_document(
        base_doc, grid, columns, rows, errors={str(k): v for k, v in errors.items()}),
        indent=1))
    (out / "sweep.csv").write_text(csv_text(columns, rows), newline="")
    return rows


def _run_local(workers: int, scenes, out: Path, done) -> int:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    if workers == 1 or len(scenes) == 1:
        for p, scene in scenes:
            try:
                done(p, run_point_local(scene, str(out / "points" / p.folder)), None)
            except Exception as exc:  # noqa: BLE001 - a point's failure is its row's
                done(p, None, f"{type(exc).__name__}: {exc}")
        return 0
    with ProcessPoolExecutor(max_workers=min(workers, len(scenes)),
                             mp_context=get_context("spawn")) as pool:
        futs = {pool.submit(run_point_local, scene, str(out / "points" / p.folder)): p
                for p, scene in scenes}
        for f in as_completed(futs):
            p = futs[f]
            try:
                done(p, f.result(), None)
            except Exception as exc:  # noqa: BLE001
                done(p, None, f"{type(exc).__name__}: {exc}")
    return 0


def _run_dask(address: str, scenes, out: Path, done) -> int:
    try:
        from distributed import Client, as_completed
    except ImportError:
        return _fail("--scheduler needs dask.distributed: pip install 'dask[distributed]'")
    try:
        client = Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        return _fail(f"--scheduler {address}: cannot connect ({exc})")
    try:
        futs = {}
        for p, scene in scenes:
            f = client.submit(run_point_files, scene, key=f"foamlab-point-{p.folder}-"
                              f"{os.getpid()}", pure=False)
            futs[f] = p
        for f in as_completed(list(futs)):
            p = futs[f]
            try:
                summary, files = f.result()
            except Exception as exc:  # noqa: BLE001
                done(p, None, f"{type(exc).__name__}: {exc}")
                continue
            _write_files(out / "points" / p.folder, files)
            done(p, summary, None)
    finally:
        client.close()
    return 0


def register(sub) -> None:
    r = sub.add_parser("sweep", help="run a grid of scenes (a parameter sweep) into a folder")
    r.add_argument("scene", nargs="?", help="base scene JSON file")
    r.add_argument("--preset", help="use a named preset as the base scene")
    r.add_argument("--grid", required=True,
                   help="grid JSON file: {\"phi\": [...], \"physics.epsilon\": [...], "
                        "\"zip\": {...}} (docs/service.md, Sweeps)")
    r.add_argument("--out", required=True, help="output folder (new or empty; see --force)")
    r.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the machine's cores)")
    r.add_argument("--scheduler", default=None,
                   help="run on a Dask cluster: its scheduler's address, tcp://HOST:PORT")
    r.add_argument("--force", action="store_true",
                   help="replace a previous sweep's files in --out (points/, sweep.json, "
                        "sweep.csv; other files are kept)")
    r.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out (the same base and grid): points whose "
                        "run ended are kept, the others run from the start")
    r.add_argument("--quiet", action="store_true", help="no per-point lines")
    r.set_defaults(func=cmd_sweep)
