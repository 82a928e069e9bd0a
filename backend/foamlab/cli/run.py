"""``foamlab run SCENE.json --out DIR``: run a scene and write its run folder."""

from __future__ import annotations

import sys

from .common import ProgressBar, _fail, claim_out, scene_and_out


def cmd_run(args) -> int:
    from ..io.rundir import RunWriter
    from ..runner import stream

    scene, out = scene_and_out(args)
    if scene is None:
        return 2
    scene, refused = with_threads(scene, args.threads)
    if refused:
        return _fail(refused, 2)
    refused = claim_out(out, args.force)
    if refused:
        return _fail(refused)
    writer = RunWriter(out, scene.model_dump(mode="json"))
    note = quasistatic_note(scene)
    if note and not args.quiet:
        print(f"foamlab: note: {note}", file=sys.stderr)
    bar = ProgressBar(sys.stderr.isatty() and not args.quiet, stages=len(scene.stages))
    summary = {}
    try:
        for fr in stream(scene):
            if fr.kind == "progress":
                bar.update(fr.data)
            elif fr.kind == "done":
                summary = fr.data
            writer.add(fr)
    except KeyboardInterrupt:
        bar.close()
        writer.finish({"ok": False, "stop_reason": "interrupted"})
        return _fail("interrupted; partial results are in " + str(out), 130)
    bar.close()
    msg = summary.get("message")
    if not args.quiet:
        print(f"{scene.name}: {summary['stop_reason']} after {summary['wall_s']:.1f} s, "
              f"N {summary['n_initial']} -> {summary['n_final']}, t* = "
              f"{summary['t_star_end']:.4g}; results in {out}")
    if msg:
        print(f"foamlab: {msg}", file=sys.stderr)
    return 0 if summary.get("ok", False) else 1


def quasistatic_note(scene) -> str | None:
    """What a user starting a quasistatic run should know of its cost, or None."""
    methods = {(st.integrator.method if st.integrator is not None else scene.integrator.method)
               for st in scene.stages}
    if "quasistatic" not in methods:
        return None
    return ("the quasistatic gas stages cost about 8x a pc2 run at epsilon = 1e-3 for "
            "N = 300-1000 and about 30x at N = 3000, whatever epsilon (docs/engine.md, "
            "\"Quasistatic coarsening\")")


def with_threads(scene, threads: int | None):
    """``(scene, None)`` with ``resources.threads`` set from ``--threads`` (if given), or
    ``(scene, message)`` when the count is not possible here (exit 2)."""
    from ..engine.parallel import max_threads

    k = scene.resources.threads if threads is None else threads
    field = "resources.threads" if threads is None else "--threads"
    limit = max_threads()
    if not 1 <= k <= limit:
        return scene, (f"{field}: at most {limit} on this machine (its cores, or "
                       f"NUMBA_NUM_THREADS), at least 1; got {k}")
    if threads is not None:
        scene = scene.model_copy(update={"resources": scene.resources.model_copy(
            update={"threads": k})})
    return scene, None


def register(sub) -> None:
    r = sub.add_parser("run", help="run a scene and write its results to a folder")
    r.add_argument("scene", nargs="?", help="scene JSON file")
    r.add_argument("--preset", help="run a named preset instead of a file")
    r.add_argument("--out", required=True,
                   help="output folder (new or empty; see --force)")
    r.add_argument("--force", action="store_true",
                   help="run into a folder that is not empty: remove the files a run and its "
                        "report write there first (other files are kept)")
    r.add_argument("--quiet", action="store_true", help="no progress bar or final line")
    r.add_argument("--threads", type=int, default=None, metavar="K",
                   help="threads of the run's kernels (sets the scene's resources.threads; "
                        "at most the cores; results do not depend on it)")
    r.set_defaults(func=cmd_run)
