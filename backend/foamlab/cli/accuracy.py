"""``foamlab accuracy SCENE --out DIR``: a work–precision study of a scene
(:mod:`foamlab.studies.accuracy`), written as accuracy.csv, accuracy.html and accuracy.json.

The options are parsed here (comma-separated numbers); their rules are those of
:class:`foamlab.studies.accuracy.StudyParams`, reported with the option's name (exit 2).
Progress goes to stderr (:class:`StudyProgress`): one line per run, updated while it runs."""

from __future__ import annotations

import json
import sys
import time

from ..studies.accuracy import (
    DEFAULT_DTS,
    DEFAULT_REF_TOL,
    DEFAULT_TOLS,
    StudyParams,
    StudyParamsError,
    run_study,
    write_csv,
    write_page,
)
from .common import _fail, claim_out, scene_and_out

OPTIONS = {"tols": "--tols", "dts": "--dts", "ref_tol": "--ref-tol", "epsilons": "--epsilons",
           "prepare": "--prepare", "epsilon_reference": "--epsilon-reference"}


def _numbers(text: str | None, option: str) -> list[float] | None:
    """Comma-separated numbers (None for an absent option); their ranges are
    :class:`StudyParams`' business."""
    if text is None:
        return None
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{option}: expected comma-separated numbers, got {text!r}") from None


def _option_errors(exc: StudyParamsError) -> str:
    """A parameter error in the words of the command line (``--tols: value 2: ...``)."""
    out = []
    for field, msg in exc.errors:
        name, _, rest = field.partition("[")
        where = f"value {int(rest.rstrip(']')) + 1}: " if rest else ""
        out.append(f"{OPTIONS.get(name, name)}: {where}{msg}")
    return "; ".join(out)


def params_from_args(args) -> StudyParams:
    """The study's parameters from the options; raises ValueError naming the option."""
    ref = _numbers(args.ref_tol, "--ref-tol")
    if len(ref) != 1:
        raise ValueError("--ref-tol: give one value")
    data = {"tols": _numbers(args.tols, "--tols"), "dts": _numbers(args.dts, "--dts"),
            "ref_tol": ref[0], "epsilons": _numbers(args.epsilons, "--epsilons") or None,
            "prepare": args.prepare, "epsilon_reference": args.epsilon_reference}
    try:
        return StudyParams.parse(data)
    except StudyParamsError as exc:
        raise ValueError(_option_errors(exc)) from None


class StudyProgress:
    """The study's progress on a stream: ``[k/total] label`` when run k starts (counted from
    1; the preparation is ``[0/total]``), then, while it runs, a bar with the run's fraction
    done, t*, N, steps and its wall time: redrawn in place on a terminal (at most every
    ``redraw`` s), a new line every ``every`` s otherwise (a log file or a pipe), so a long
    reference run is visibly moving; each run's last frame (its end) is always shown."""

    WIDTH = 20

    def __init__(self, stream=None, *, every: float = 10.0, redraw: float = 0.2):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty()) if isatty is not None else False
        self.every, self.redraw = float(every), float(redraw)
        self.head = ""
        self.t_study = time.perf_counter()
        self.t_run = self.t_study
        self.last = -float("inf")
        self.open_line = False  # a redrawn line without its newline yet
        self.pending = None  # the last frame not shown (throttled)

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _close_line(self) -> None:
        if self.open_line:
            self._write("\n")
            self.open_line = False

    def _flush(self) -> None:
        """Show the last frame held back by the throttle (a run's final state)."""
        if self.pending is not None:
            self._show(self.pending, time.perf_counter())
            self.pending = None

    def run_started(self, d: dict) -> None:
        """``progress`` of :func:`run_study`: ``{"done", "total", "label"}`` before each run."""
        self._flush()
        self._close_line()
        now = time.perf_counter()
        if d["label"] == "done":
            self._write(f"[{d['total']}/{d['total']}] done: {d['total']} runs in "
                        f"{now - self.t_study:.0f} s\n")
            return
        k = d["done"] if d.get("preparing") else d["done"] + 1
        self.head = f"[{k}/{d['total']}] {d['label']}"
        self.t_run, self.last = now, now
        if self.tty:
            self._write(self.head)
            self.open_line = True
        else:
            self._write(self.head + "\n")

    def run_progress(self, d: dict) -> None:
        """The running run's engine progress (``progress`` 0..1, ``t_star``, ``N``,
        ``steps``)."""
        now = time.perf_counter()
        if now - self.last < (self.redraw if self.tty else self.every):
            self.pending = d  # shown when the run ends, unless a later frame replaces it
            return
        self.pending = None
        self._show(d, now)

    def _show(self, d: dict, now: float) -> None:
        self.last = now
        p = min(max(float(d.get("progress") or 0.0), 0.0), 1.0)
        fill = round(p * self.WIDTH)
        bar = "#" * fill + "." * (self.WIDTH - fill)
        text = (f"{self.head}  [{bar}] {100 * p:3.0f}%  t*={float(d.get('t_star') or 0):.4g}  "
                f"N={d.get('N')}  steps={d.get('steps')}  {now - self.t_run:.0f} s")
        if self.tty:
            self._write("\r" + text + "\x1b[K")
            self.open_line = True
        else:
            self._write(text + "\n")

    def finish(self) -> None:
        self._flush()
        self._close_line()


def cmd_accuracy(args) -> int:
    try:
        params = params_from_args(args)
    except ValueError as exc:
        return _fail(str(exc))
    scene, out = scene_and_out(args)
    if scene is None:
        return 2
    refused = claim_out(out, args.force, owned=STUDY_FILES)
    if refused:
        return _fail(refused)

    shown = None if args.quiet else StudyProgress()
    try:
        outcome = run_study(scene, params,
                            progress=shown.run_started if shown else None,
                            run_progress=shown.run_progress if shown else None,
                            prepare_progress=shown.run_progress if shown else None)
    except ValueError as exc:
        return _fail(str(exc))
    except RuntimeError as exc:
        return _fail(str(exc), 1)
    finally:
        if shown is not None:
            shown.finish()
    rows = outcome.rows
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "accuracy.csv")
    write_page(rows, out / "accuracy.html", f"{scene.name}: error vs wall time")
    (out / "accuracy.json").write_text(json.dumps(
        {"scene": scene.model_dump(mode="json"), "ref_tol": params.ref_tol,
         "params": params.model_dump(), "rows": rows}, indent=1, default=str))
    if not args.quiet:
        for r in rows:
            print(row_line(r))
        print(f"results in {out}")
    return 0


def _num(v, spec: str) -> str:
    """A value of a study row for the terminal; "-" where the row has none (the quasistatic
    run has no epsilon, a reference no error)."""
    if v is None or v == "":
        return "-"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def row_line(r: dict) -> str:
    """One accuracy.csv row as the line ``foamlab accuracy`` prints."""
    return (f"{r['method']:11s} tol={r['tol'] or '':<8} dt={r['dt'] or '':<6} "
            f"eps={_num(r['epsilon'], '<7g'):<7} {_num(r['wall_s'], '8.2f')} s  "
            f"steps={r['steps']}  err R@N={_num(r['err_mean_R_same_N'], '.2e')} "
            f"removal={_num(r['dt_star_removal'], '.2e')} R={_num(r['err_mean_R'], '.2e')} "
            f"N={_num(r['err_N'], '.2e')} z={_num(r['err_z'], '.2e')} {r['note']}")


STUDY_FILES = ("accuracy.csv", "accuracy.html", "accuracy.json")


def register(subparsers) -> None:
    """Add ``foamlab accuracy`` to the CLI."""
    a = subparsers.add_parser("accuracy", help="work–precision study of a scene "
                              "(error vs wall time for pc2 tolerances and euler steps)")
    a.add_argument("scene", nargs="?", help="scene JSON file")
    a.add_argument("--preset", help="study a named preset instead of a file")
    a.add_argument("--out", required=True, help="output folder (new or empty; see --force)")
    a.add_argument("--force", action="store_true",
                   help="write into a non-empty --out, replacing only a study's files "
                        "(accuracy.csv, .html, .json)")
    a.add_argument("--tols", default=",".join(f"{t:g}" for t in DEFAULT_TOLS),
                   help="pc2 tolerances, comma-separated")
    a.add_argument("--dts", default=",".join(f"{d:g}" for d in DEFAULT_DTS),
                   help="euler step sizes (mechanical time), comma-separated; '' for none")
    a.add_argument("--ref-tol", default=f"{DEFAULT_REF_TOL:g}", help="reference pc2 tolerance")
    a.add_argument("--epsilons", default=None,
                   help="coarsening rates (at least two) compared with the quasistatic limit "
                        "(a 'quasistatic' row; see --epsilon-reference)")
    a.add_argument("--epsilon-reference", choices=("quasistatic", "smallest"),
                   default="quasistatic",
                   help="compare the --epsilons runs with the quasistatic run (default) or "
                        "with the run at the smallest epsilon")
    a.add_argument("--prepare", choices=("shared", "each"), default="shared",
                   help="run the preparation stages once (default) or in every run")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_accuracy)
