"""``foamlab reproduce [--quick] --out DIR``: the paper's study (Khakalo et al. 2018) as sweeps,
its analysis, the claims table and the figures (docs/reproduction.md).

Output::

    DIR/reproduce.json                the plan: mode, seeds, each sweep's base scene and grid
    DIR/sweeps/<name>/                one sweep folder per sweep of the plan, as ``foamlab
                                      sweep`` writes it (points/<index>-<label>/, sweep.json,
                                      sweep.csv)
    DIR/jamming/                      the jamming study without coarsening (quick and full)
    DIR/summary.json                  fitted quantities, run parameters, jamming, claims
    DIR/claims.json                   the claims, run parameters and timing alone (small)
    DIR/claims.md                     the claims table in Markdown (claim, paper, ours, verdict)
    DIR/figures/*.html, *.png, data/  the figures (offline HTML; PNG where Chromium is found)

Points run on ``--workers`` local processes or on the Dask cluster at ``--scheduler``, through
the functions of ``foamlab sweep``. Rerunning with the same ``--out`` skips every point whose
folder holds a ``summary.json`` and the same scene (a run writes its summary last), so an
interrupted study continues where it stopped; ``--force`` starts again.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from .common import _fail
from .sweep import finished_point, run_points, split_finished, write_sweep_table

PLAN_JSON = "reproduce.json"
OWNED = (PLAN_JSON, "summary.json", "claims.json", "claims.md")
OWNED_DIRS = ("sweeps", "figures", "jamming")


def _claim(out: Path, plan_doc: dict, force: bool) -> str | None:
    """Refuse an --out that is not this study's (or replace our files with --force)."""
    if not out.is_dir() or not any(out.iterdir()):
        return None
    if force:
        for name in OWNED:
            (out / name).unlink(missing_ok=True)
        for name in OWNED_DIRS:
            shutil.rmtree(out / name, ignore_errors=True)
        return None
    plan_path = out / PLAN_JSON
    if not plan_path.is_file():
        names = sorted(p.name for p in out.iterdir())
        return (f"--out {str(out)!r} is not empty and holds no {PLAN_JSON} "
                f"({', '.join(names[:5])}); choose another --out, or give --force to use it "
                "(the study's files there are replaced, others kept)")
    try:
        old = json.loads(plan_path.read_text())
    except ValueError:
        return f"--out: {plan_path} is not valid JSON; give --force to start again"
    if old != json.loads(json.dumps(plan_doc)):
        what = (f"mode {old.get('mode')!r}, {old.get('seeds')} seeds"
                if isinstance(old, dict) else "another plan")
        return (f"--out {str(out)!r} holds a study with another plan ({what}; this one: mode "
                f"{plan_doc['mode']!r}, {plan_doc['seeds']} seeds); resume it with the same "
                "options, give --force to start again, or choose another --out")
    return None


def finished_rows(spec, sweep_dir: Path) -> list[dict]:
    """The rows of ``spec``'s points as they stand, running and touching nothing: finished
    points ``completed`` (or ``failed`` / ``cancelled`` from their summary), the others
    ``not run`` (``--report-only``)."""
    from ..scene import load_scene
    from ..studies.sweep import expand_scenes
    from ..studies.sweep.table import point_row

    rows = []
    for p, s in expand_scenes(spec.base, spec.grid):
        scene = s.model_dump(mode="json")
        summary = finished_point(sweep_dir / "points" / p.folder, scene)
        status = ("not run" if summary is None else "completed" if summary.get("ok") else
                  "cancelled" if summary.get("stop_reason") == "cancelled" else "failed")
        rows.append(point_row(p.index, p.label, p.values, status, f"points/{p.folder}",
                              summary, []))
    load_scene(spec.base)  # the base scene is valid (as run_sweep checks it)
    return rows


def run_sweep(spec, sweep_dir: Path, *, workers, scheduler, say,
              ran: dict | None = None) -> tuple[list[dict], int]:
    """Run the points of ``spec`` not finished yet into ``sweep_dir`` and write its table;
    returns the rows and an exit code (non-zero: the scheduler could not be reached);
    ``ran[spec.name]`` gets the number of points this call ran."""
    ran = {} if ran is None else ran
    from ..scene import load_scene
    from ..studies.sweep import expand_scenes

    points = expand_scenes(spec.base, spec.grid)
    base_doc = load_scene(spec.base).model_dump(mode="json")
    scenes = [(p, s.model_dump(mode="json")) for p, s in points]
    (sweep_dir / "points").mkdir(parents=True, exist_ok=True)
    errors: dict[int, str] = {}
    summaries, todo = split_finished(sweep_dir / "points", scenes)
    say(f"{spec.name}: {len(scenes)} points, {len(scenes) - len(todo)} already done, "
        f"{len(todo)} to run")
    t0 = time.perf_counter()

    def done(p, summary, err) -> None:
        if err is not None:
            errors[p.index] = err
        else:
            summaries[p.index] = summary
        status = "error: " + err if err else summary.get("stop_reason", "?")
        wall = (summary or {}).get("wall_s")
        say(f"  [{len(summaries) + len(errors)}/{len(scenes)}] {spec.name}/{p.folder}: "
            f"{status}" + (f" ({wall:.0f} s)" if isinstance(wall, int | float) else "")
            + f", {time.perf_counter() - t0:.0f} s since start")

    rc = run_points(todo, sweep_dir, done, workers=workers, scheduler=scheduler) if todo else 0
    if rc:
        return [], rc
    ran[spec.name] = len(todo)
    return write_sweep_table(sweep_dir, base_doc, spec.grid, scenes, summaries, errors), 0


def cmd_reproduce(args) -> int:
    from ..studies.reproduce import plan_document, study_plan, write_results

    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers must be at least 1 (got {args.workers})")
    if args.scheduler is not None and not args.scheduler.strip():
        return _fail("--scheduler needs an address, e.g. tcp://127.0.0.1:8786")
    if args.workers is not None and args.scheduler:
        return _fail("--workers and --scheduler exclude each other (the cluster's workers "
                     "run the points)")
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    try:
        plan = study_plan(mode, args.seeds)
    except ValueError as exc:
        return _fail(str(exc))
    seeds = len(plan[0].grid.get("seed", [])) or args.seeds
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out {args.out!r} exists and is not a folder")
    plan_doc = plan_document(mode, seeds, plan)
    say = (lambda *a: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    if args.report_only:
        return _report_only(args, out, mode, plan, plan_doc, say)
    refused = _claim(out, plan_doc, args.force)
    if refused:
        return _fail(refused)
    out.mkdir(parents=True, exist_ok=True)
    from ..io.rundir import dumps

    (out / PLAN_JSON).write_text(dumps(plan_doc, indent=1))
    t0 = time.perf_counter()
    tables: dict = {}
    ran: dict = {}
    try:
        for spec in plan:
            rows, rc = run_sweep(spec, out / "sweeps" / spec.name, workers=args.workers,
                                 scheduler=args.scheduler, say=say, ran=ran)
            if rc:
                return rc
            tables[spec.name] = rows
    except KeyboardInterrupt:
        return _fail(f"interrupted; finished points are kept: rerun the same command to "
                     f"continue ({out})", 130)
    sweeps_wall = time.perf_counter() - t0
    summary = write_results(out, mode, plan, tables, workers=args.workers,
                            scheduler=args.scheduler, say=say, png=not args.no_png,
                            timing={"sweeps_wall_s": sweeps_wall, "points_run": ran})
    failed = [f"{name}/{r['label']}" for name, rows in tables.items() for r in rows
              if r["status"] != "completed"]
    if not args.quiet:
        n = sum(len(r) for r in tables.values())
        print(f"reproduce ({mode}): {n} points, {n - len(failed)} completed, "
              f"{len(summary.get('claims', []))} claims; {time.perf_counter() - t0:.0f} s; "
              f"results in {out}")
    return 1 if failed else 0


def _report_only(args, out: Path, mode: str, plan, plan_doc: dict, say) -> int:
    """``--report-only``: summary, claims and figures from the points finished so far; runs
    no point and leaves the sweep folders (and a study still running into them) alone."""
    from ..studies.reproduce import write_results

    if args.force:
        return _fail("--report-only and --force exclude each other (--report-only removes "
                     "nothing)")
    if not (out / PLAN_JSON).is_file():
        return _fail(f"--report-only: {str(out)!r} holds no {PLAN_JSON}; it reports on a "
                     "folder where this study was started")
    refused = _claim(out, plan_doc, False)
    if refused:
        return _fail(refused)
    t0 = time.perf_counter()
    tables = {spec.name: finished_rows(spec, out / "sweeps" / spec.name) for spec in plan}
    missing = {n: sum(r["status"] == "not run" for r in rows) for n, rows in tables.items()}
    for n, rows in tables.items():
        say(f"{n}: {len(rows) - missing[n]} of {len(rows)} points finished")
    summary = write_results(out, mode, plan, tables, workers=args.workers,
                            scheduler=args.scheduler, say=say, png=not args.no_png,
                            timing={"report_only": True}, partial=missing)
    if not args.quiet:
        left = sum(missing.values())
        print(f"reproduce ({mode}, report only): {left} points not finished yet, "
              f"{len(summary.get('claims', []))} claims; {time.perf_counter() - t0:.0f} s; "
              f"results in {out}")
    return 0


def register(sub) -> None:
    import argparse

    r = sub.add_parser("reproduce", help="run the paper's study (sweeps, analysis, figures, "
                                         "claims) into a folder",
                       description="Run the study of Khakalo et al. (2018) as sweeps, analyse "
                                   "it, and write DIR/summary.json and DIR/figures/ "
                                   "(docs/reproduction.md). Rerun to resume.")
    r.add_argument("--quick", action="store_true",
                   help="smaller N, fewer φ and seeds (minutes instead of hours)")
    r.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # tests only
    r.add_argument("--out", required=True, help="output folder (new, or this study's to resume)")
    r.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the machine's cores)")
    r.add_argument("--scheduler", default=None,
                   help="run on a Dask cluster: its scheduler's address, tcp://HOST:PORT")
    r.add_argument("--seeds", type=int, default=None,
                   help="seeds per φ (default 3; 2 with --quick)")
    r.add_argument("--force", action="store_true",
                   help="start again: remove the study's files in --out first")
    r.add_argument("--no-png", action="store_true",
                   help="HTML figures only (PNG needs Chromium and playwright)")
    r.add_argument("--report-only", action="store_true",
                   help="write the summary, claims and figures from the points finished so "
                        "far; run nothing (a study still running into DIR is not disturbed)")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.set_defaults(func=cmd_reproduce)
