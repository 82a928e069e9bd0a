"""What accuracy costs in time: work–precision studies of a scene (docs/model.md §3).

:func:`accuracy_study` runs one scene with ``pc2`` at a ladder of tolerances, with fixed-step
``euler`` at several ``dt``, and optionally at several coarsening rates ``epsilon``, and
compares each run's series with a tight-tolerance reference run.

Choices (docs/accuracy.md explains them with measurements):

- **Shared preparation.** The stages before the first gas-exchanging stage (compress, relax)
  run once, with the scene's own integrator; every run of the study starts from that prepared
  state (as an explicit initial state), so the study measures the error of the coarsening
  dynamics and not the (chaotic) sensitivity of random-packing preparation to the tolerance.
  ``prepare="each"`` runs the whole scene every time instead.
- **Common t* grid.** Series rows are the first state at or after each multiple ``g`` of
  ``output.series_dt_star``, so rows of different runs sit at slightly different t* (up to
  one step of that run after ``g``). Each run is compared at its own rows, which are exact
  states of its discrete trajectory, and the reference is evaluated at exactly those t*: the
  reference run records its state after every accepted step, and its value at t* is that of
  its last step at or before t* (a zero-order hold, exact up to one reference step), except
  <R> between two reference steps with the same N, which is interpolated linearly (smooth
  there). Nothing else is interpolated: N(t*) is a step function, z(t*) jumps at contact
  changes and <R>(t*) jumps at every removal, so linear interpolation between rows a
  ``series_dt_star`` apart (or holding the last row before ``g``) would put an error of
  order 1/N into every comparison near a removal, whatever the tolerance.
- **Errors** are the largest relative deviation from the reference over those rows,
  ``max |a - a_ref| / |a_ref|``. N, z and (through the removals) <R> are discontinuous, so
  these errors are quantised: one removal happening on the other side of a comparison time
  costs 1/N, one contact 2/(N z). Two continuous measures are added: ``err_mean_R_same_N``
  (the <R> error over the rows where both runs have the same N) and ``dt_star_removal`` (the
  largest shift in t* of the time at which N first fell below n, over the levels n both runs
  reached; every run records its removal events, a step at a time).
- A run that fails (an unstable ``euler`` step size, the pc2 step floor, any exception) is
  recorded with NaN errors and a note; the study continues.
- The runs are observed through the engine's per-step hook (``Simulation.frames(on_step=...)``)
  and cancelled through its stop path (the hook returns true: stop_reason "cancelled"); the study
  never reads engine internals.

Parameters: :mod:`.params` (one model for the function, the CLI and the HTTP route); the
rows' columns and CSV: :mod:`.table`; the HTML page: :mod:`.page`; ``foamlab accuracy`` is
:mod:`foamlab.cli.accuracy`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ...scene import Scene, load_scene
from ...scene.schema import Probes, Until
from .params import StudyParams
from .table import ERROR_COLUMNS, EXTRA_ERROR_COLUMNS

DENSE_KEYS = ("t_star", "N", "mean_R", "z")


class StudyCancelled(Exception):
    """Raised out of :func:`accuracy_study` once its ``should_stop`` said so (the runs
    themselves stop through the engine's stop path, stop_reason "cancelled")."""


@dataclass
class StudyOutcome:
    """What :func:`run_study` returns: the rows finished, and whether the study was
    cancelled (then ``rows`` holds those finished before)."""

    rows: list[dict] = field(default_factory=list)
    cancelled: bool = False


def _throttled(should_stop: Callable[[], bool] | None, every: float = 0.05):
    """``should_stop`` called at most every ``every`` seconds; once true, true for good.
    ``poll(force=True)`` asks it now whatever the time since the last call: the study does
    so before every run, so a stop asked between two runs never lets the next one start."""
    if should_stop is None:
        return None
    state = {"last": 0.0, "stop": False}

    def poll(force: bool = False) -> bool:
        now = time.perf_counter()
        if not state["stop"] and (force or now - state["last"] >= every):
            state["last"] = now
            state["stop"] = bool(should_stop())
        return state["stop"]

    return poll


# -- preparation ---------------------------------------------------------------------------
def _gas_stage_index(scene: Scene) -> int | None:
    from ...engine.effects import REGISTRY

    for k, st in enumerate(scene.stages):
        if any(getattr(REGISTRY[e], "exchanges_gas", False) for e in st.effects):
            return k
    return None


def study_scene_errors(scene: Scene) -> list[tuple[str, str]]:
    """Why a (valid) scene cannot be studied, as ``(field, reason)`` pairs; empty if it can."""
    errs = []
    if _gas_stage_index(scene) is None:
        errs.append(("stages", "the scene has no gas-exchanging stage to study"))
    if not scene.output.series_dt_star:
        errs.append(("output.series_dt_star", "the study compares series on a t* grid"))
    return errs


def prepare_study_scene(scene, should_stop: Callable[[], bool] | None = None,
                        run_progress: Callable[[dict], None] | None = None
                        ) -> tuple[Scene, dict]:
    """The scene the study's runs start from, and a description of the preparation.

    The stages before the first gas-exchanging stage run once (scene's own integrator); the
    returned scene has the prepared state as its explicit ``initial`` (n, phi, dim and radius
    then follow from it) and only the remaining stages. ``<R_in>`` is unchanged (preparation
    moves no gas). Scenes without a preparation (or whose preparation leaves a sheared box)
    are returned as they are. ``should_stop`` is polled after every step (the engine's
    per-step hook; a true answer stops it); a cancelled preparation has ``info["cancelled"]``
    true. ``run_progress`` gets the preparation's engine progress frames.
    """
    from ...engine.geometry import wrap_positions
    from ...engine.simulation import Simulation

    sc = load_scene(scene)
    k = _gas_stage_index(sc)
    if not k:  # no gas stage, or it is the first stage: nothing to share
        return sc, {"prepared": False, "wall_s": 0.0}
    prep = sc.model_copy(update={"stages": sc.stages[:k], "probes": Probes(),
                                 "output": sc.output.model_copy(update={"snapshots": 0})})
    sim = Simulation(prep)
    t0 = time.perf_counter()
    stop = (lambda _step: should_stop()) if should_stop is not None else None
    for fr in sim.frames(on_step=stop):
        if fr.kind == "progress" and run_progress is not None:
            run_progress(fr.data)
        if fr.kind == "done" and fr.data["stop_reason"] == "cancelled":
            return sc, {"prepared": False, "wall_s": time.perf_counter() - t0,
                        "cancelled": True}
        if fr.kind == "done" and not fr.data["ok"]:
            raise RuntimeError(f"preparation failed: {fr.data['message']}")
    wall = time.perf_counter() - t0
    st = sim.state
    if st.tilt != 0.0:
        return sc, {"prepared": False, "wall_s": 0.0, "note": "sheared preparation"}
    # validated anew: n, phi and dim follow the explicit initial state (Scene._from_initial)
    rest = sc.model_dump(exclude={"n", "phi", "dim", "radius", "initial", "stages", "name"})
    out = Scene.model_validate({
        **rest, "name": f"{sc.name} (prepared)", "stages": sc.stages[k:],
        "initial": {"box": st.box.tolist(), "positions": wrap_positions(st.x, st.box, 0.0)
                    .tolist(), "radii": st.rad.tolist()}})
    info = {"prepared": True, "wall_s": wall, "n": st.n,
            "stages": [s["stop"] for s in sim.stage_reports]}
    return out, info


# -- runs ----------------------------------------------------------------------------------
def _variant(base: Scene, integrator: dict, epsilon: float | None = None) -> Scene:
    """``base`` with another integrator (``dt`` cleared unless given), optionally another
    epsilon, no probes, no snapshots and no radius PDF."""
    update = {"integrator": base.integrator.model_copy(update={"dt": None, **integrator}),
              "probes": Probes(),
              "output": base.output.model_copy(update={"snapshots": 0, "radius_pdf": None})}
    if epsilon is not None:
        update["physics"] = base.physics.model_copy(update={"epsilon": float(epsilon)})
    return base.model_copy(update=update)


def _run(scene: Scene, record_states: bool = False,
         should_stop: Callable[[], bool] | None = None,
         run_progress: Callable[[dict], None] | None = None) -> dict:
    """Run a scene; returns its series rows, removal events, summary and wall time, or the
    failure (``ok`` false, ``note`` says why); ``cancelled`` when ``should_stop`` stopped it.

    ``events`` lists ``(t*, N before, N after)`` for every step that removed bubbles.
    With ``record_states`` (a run that others are compared with), ``dense`` also holds
    ``t_star``, ``N``, ``mean_R``, ``z`` after every accepted step. Both come from the
    engine's per-step hook (``frames(on_step=...)``), which also polls ``should_stop`` (a
    true answer stops the run, stop_reason "cancelled"); ``run_progress`` gets the engine's
    progress frame data (one per chunk, about every 0.25 s).
    """
    from ...engine.simulation import Simulation

    rows, dense, events, summary = [], [], [], {}
    t0 = time.perf_counter()
    try:
        sim = Simulation(scene)
        n_last = sim.state.n

        def on_step(step) -> bool:
            nonlocal n_last
            if step.n != n_last:
                events.append((step.t_star, n_last, step.n))
                n_last = step.n
            if record_states:
                r = step.observe()
                dense.append((r["t_star"], r["N"], r["mean_R"], r["z"]))
            return should_stop is not None and should_stop()

        for fr in sim.frames(on_step=on_step):
            if fr.kind == "series":
                r = fr.data["row"]
                rows.append(r)
                if record_states:
                    dense.append((r["t_star"], r["N"], r["mean_R"], r["z"]))
            elif fr.kind == "progress" and run_progress is not None:
                run_progress(fr.data)
            elif fr.kind == "done":
                summary = fr.data
    except Exception as exc:  # noqa: BLE001 - any failure becomes a recorded row
        return {"ok": False, "wall_s": time.perf_counter() - t0, "series": None,
                "dense": None, "events": None, "summary": {}, "cancelled": False,
                "note": f"{type(exc).__name__}: {exc}"}
    wall = time.perf_counter() - t0
    series = {k: np.array([r[k] for r in rows], dtype=float) for k in DENSE_KEYS}
    finite = all(np.all(np.isfinite(v)) for v in series.values())
    out = {"wall_s": wall, "series": series, "events": events, "summary": summary,
           "dense": None, "note": summary.get("message") or "",
           "cancelled": summary.get("stop_reason") == "cancelled"}
    if record_states:
        d = np.array(dense, dtype=float).reshape(-1, 4)
        out["dense"] = {k: d[:, c] for c, k in enumerate(DENSE_KEYS)}
        finite = finite and bool(np.all(np.isfinite(d)))
        out["note"] = (out["note"] + "; " if out["note"] else "") + \
            "state observed after every step (its wall time includes that)"
    if not finite:
        out["note"] = (out["note"] + "; " if out["note"] else "") + \
            "non-finite values in the series (unstable)"
    out["ok"] = bool(summary.get("ok", False)) and finite
    return out


def comparison_rows(series: dict, dt_star: float) -> dict:
    """The rows a run is compared at: the gas stage's first state (the last row with t* = 0)
    and the first row at or after each later multiple of ``dt_star``. Stage-end rows are left
    out: an ``n_below`` stop ends exactly at a removal, where N and <R> jump."""
    ts = series["t_star"]
    zero = np.flatnonzero(ts <= 0.0)
    start = int(zero[-1]) if zero.size else 0
    keep = [start]
    last_bin = 0
    for k in range(start + 1, ts.size):
        b = math.floor(ts[k] / dt_star + 1e-9)
        if b > last_bin:
            keep.append(k)
            last_bin = b
    idx = np.array(keep, dtype=np.int64)
    return {k: v[idx] for k, v in series.items()}


def reference_at(dense: dict, t_star: np.ndarray) -> dict:
    """The reference's state at the given t*: N and z of its last step at or before each
    (zero-order hold of the discrete trajectory, exact up to one reference step, so the step
    functions N(t*) and z(t*) stay sharp); <R> the same, except between two reference steps
    with the same N (no removal between them, where <R> is smooth), where it is interpolated
    linearly (exact to second order in the reference step: the hold's first-order error,
    d<R>/dt* times a reference step, would otherwise be a floor of every run's <R> error)."""
    ts = dense["t_star"]
    last = ts.size - 1
    idx = np.clip(np.searchsorted(ts, t_star, side="right") - 1, 0, last)
    out = {k: dense[k][idx] for k in ("N", "mean_R", "z")}
    nxt = np.minimum(idx + 1, last)
    span = ts[nxt] - ts[idx]
    smooth = (nxt > idx) & (dense["N"][nxt] == dense["N"][idx]) & (span > 0) & \
        (t_star > ts[idx])
    if smooth.any():
        i, j = idx[smooth], nxt[smooth]
        w = (t_star[smooth] - ts[i]) / span[smooth]
        r = dense["mean_R"]
        out["mean_R"] = out["mean_R"].astype(float).copy()
        out["mean_R"][smooth] = r[i] + w * (r[j] - r[i])
    return out


def removal_times(events: list[tuple[float, int, int]]) -> dict[int, float]:
    """t* at which N first fell below n, for every level n the run passed."""
    out = {}
    for ts, before, after in events:
        for n in range(after + 1, before + 1):
            out.setdefault(n, ts)
    return out


def relative_errors(ref: dict, run: dict, dt_star: float) -> dict:
    """A run's deviation from the reference ``ref`` (a run with ``dense`` states).

    ``err_*``: largest relative deviation over the run's comparison rows
    (:func:`comparison_rows`) up to the reference's last step, the reference evaluated at
    exactly those t* (:func:`reference_at`). ``err_mean_R_same_N``: the same for <R> over
    the rows where both runs have the same N (the smooth part of the error, without the jumps
    of <R> at removals). ``dt_star_removal``: the largest shift in t* of the removal times
    (the time N first fell below n, over the levels n both runs reached).
    """
    dense = ref["dense"]
    s = comparison_rows(run["series"], dt_star)
    sel = s["t_star"] <= dense["t_star"][-1]
    ts = s["t_star"][sel]
    b = reference_at(dense, ts)
    out = {"grid_points": int(ts.size)}
    rel = {}
    for key in ("mean_R", "N", "z"):
        a, ref_v = s[key][sel], b[key]
        with np.errstate(divide="ignore", invalid="ignore"):
            # relative error; where the reference is 0 (z of an unjammed state) it is 0 if
            # the run is 0 too and undefined (inf) otherwise
            rel[key] = np.where(ref_v != 0, np.abs(a - ref_v) / np.abs(ref_v),
                                np.where(a == ref_v, 0.0, np.inf))
        out[f"err_{key}"] = float(rel[key].max()) if ts.size else math.nan
    same = s["N"][sel] == b["N"]
    out["err_mean_R_same_N"] = float(rel["mean_R"][same].max()) if same.any() else math.nan
    t_ref, t_run = removal_times(ref["events"]), removal_times(run["events"])
    common = sorted(set(t_ref) & set(t_run))
    out["dt_star_removal"] = (max(abs(t_run[n] - t_ref[n]) for n in common) if common
                              else math.nan)
    return out


def _row(method, tol, dt, epsilon, role, r, errs) -> dict:
    s = r["summary"]
    integ = s.get("integrator", {})
    stages = s.get("stages", [])
    row = {
        "method": method, "tol": tol, "dt": dt, "epsilon": epsilon, "role": role,
        "wall_s": round(float(r["wall_s"]), 4),
        "steps": integ.get("accepted"), "rejected": integ.get("rejected"),
        "evaluations": sum(st.get("evaluations", 0) for st in stages) if stages else None,
        "n_final": s.get("n_final"), "t_star_end": s.get("t_star_end"),
        "grid_points": errs.get("grid_points"),
        "stop_reason": s.get("stop_reason", "error"), "ok": bool(r["ok"]),
        "note": r["note"],
    }
    for c in ERROR_COLUMNS + EXTRA_ERROR_COLUMNS:
        row[c] = errs.get(c, math.nan)
    if method == "euler" and row["ok"] and max(row["err_mean_R"], row["err_N"]) > 0.5:
        row["note"] = (row["note"] + "; " if row["note"] else "") + \
            "error above 50%: dt is beyond the stability limit of the elastic relaxation"
    return row


def _plan(params: StudyParams, eps_tol: float) -> list[tuple]:
    """The runs, in order: ``(method, tol, dt, epsilon, role)``."""
    plan = [("pc2", params.ref_tol, None, None, "reference")]
    plan += [("pc2", t, None, None, "tol") for t in params.tols]
    plan += [("euler", None, d, None, "dt") for d in params.dts]
    if params.epsilons and params.epsilon_reference == "quasistatic":
        plan.append(("quasistatic", eps_tol, None, None, "epsilon"))
    plan += [("pc2", eps_tol, None, e, "epsilon") for e in sorted(params.epsilons or [])]
    return plan


def _gas_stages_quasistatic(base: Scene, tol: float) -> Scene:
    """``base`` (a study variant) with its gas-exchanging stages integrated quasistatically at
    volume tolerance ``tol``."""
    from ...engine.effects import REGISTRY
    from ...scene.schema import StageIntegrator

    stages = [st.model_copy(update={"integrator": StageIntegrator(method="quasistatic")})
              if any(REGISTRY[e].exchanges_gas for e in st.effects) else st
              for st in base.stages]
    qs = base.integrator.quasistatic.model_copy(update={"tol": float(tol)})
    integ = base.integrator.model_copy(update={"quasistatic": qs})
    return load_scene(base.model_copy(update={"stages": stages, "integrator": integ})
                      .model_dump())


def observed_order(errs: list[tuple[float, float]]) -> list[float]:
    """Slopes of log(error) against log(epsilon) between consecutive epsilons (NaN where an
    error is zero or not finite): the observed order of the epsilon -> 0 convergence."""
    out = [math.nan]
    for (e0, a0), (e1, a1) in zip(errs, errs[1:], strict=False):
        ok = all(math.isfinite(v) and v > 0 for v in (a0, a1)) and e0 != e1
        out.append(math.log(a1 / a0) / math.log(e1 / e0) if ok else math.nan)
    return out


def _warm_up(base: Scene, plan: list[tuple] | None = None) -> None:
    """Five steps per stage of every method the plan runs (pc2, and euler and quasistatic
    where it has them), untimed: it loads or compiles their kernels, so the first timed run
    of a method does not carry its compilation (a fresh install's first euler run measured 7x
    its later ones, the quasistatic 3x)."""
    methods = {"pc2": {"method": "pc2", "tol": base.integrator.tol}}
    for method, tol, dt, _eps, _role in plan or []:
        if method == "euler" and "euler" not in methods:
            methods["euler"] = {"method": "euler", "dt": dt}
        elif method == "quasistatic" and "quasistatic" not in methods:
            methods["quasistatic"] = {"method": "pc2", "tol": tol}
    for method, integ in methods.items():
        warm = _variant(base, integ)
        if method == "quasistatic":
            warm = _gas_stages_quasistatic(warm, integ["tol"])
        stages = [st.model_copy(update={"until": Until(steps=5)}) for st in warm.stages]
        _run(warm.model_copy(update={"stages": stages}))


def run_study(scene, params: StudyParams | None = None, *,
              progress: Callable[[dict], None] | None = None, eps_tol: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              on_row: Callable[[int, dict], None] | None = None,
              run_progress: Callable[[dict], None] | None = None,
              prepare_progress: Callable[[dict], None] | None = None) -> StudyOutcome:
    """Work–precision study of ``scene`` (dict, JSON text or Scene) with ``params``
    (:class:`StudyParams`, default values if None); one row per run (columns of
    :data:`.table.COLUMNS`).

    Runs: the reference (``pc2`` at ``ref_tol``, ``role = "reference"``, zero error by
    construction), ``pc2`` at each of ``tols``, ``euler`` at each of ``dts``, and, if
    ``epsilons`` is given, ``pc2`` at ``eps_tol`` (default: the smallest of ``tols`` and the
    scene's tol) for each epsilon; the epsilon runs are compared with the quasistatic run
    (``params.epsilon_reference = "quasistatic"``, the default: its gas stages with
    ``integrator.method = "quasistatic"`` at volume tolerance ``eps_tol``, a row with method
    ``quasistatic`` and ``role = "epsilon_reference"``) or with the run at the smallest
    epsilon (``"smallest"``), and show how far each epsilon is from the quasistatic limit;
    the notes of the epsilon rows give the observed order in epsilon of each error, between
    consecutive epsilons. Errors (columns ``err_mean_R``, ``err_N``,
    ``err_z``) are the largest relative deviations over the common t* grid (module
    docstring); failed runs have NaN errors and a ``note``. ``wall_s`` is the run's wall time
    (the shared preparation excluded). ``progress`` receives ``{"done", "total", "label"}``
    before each run.

    For a service (all optional): ``should_stop`` is polled before every run and after every
    step of the preparation and of every run (through the engine's per-step hook, at most
    every 0.05 s); once it returns true the running run stops with stop_reason "cancelled"
    and the study returns with ``cancelled`` set. ``on_row(index, row)`` receives each row
    as soon as it is known: the reference and tol/dt rows after their run, the epsilon rows
    together at the end (they are compared with the smallest-epsilon run). ``run_progress``
    receives the running run's engine progress data (``progress`` 0..1 of that run,
    ``t_star``, ``N``, ...) about every 0.25 s; ``prepare_progress`` those of the shared
    preparation, which ``progress`` announces first as ``{"done": 0, "total", "label",
    "preparing": True}`` (only when given, so a caller counting runs is not confused).
    Raises ValueError for a scene that cannot be studied, RuntimeError when the preparation
    or the reference run fails.
    """
    params = params if params is not None else StudyParams()
    sc = load_scene(scene)
    for fld, msg in study_scene_errors(sc):
        raise ValueError(f"{fld}: {msg}")
    dt_star = sc.output.series_dt_star
    poll = _throttled(should_stop)
    outcome = StudyOutcome()
    epsilon0 = float(sc.physics.epsilon)
    eps_tol = float(eps_tol) if eps_tol is not None else \
        min([*params.tols, sc.integrator.tol])
    plan = _plan(params, eps_tol)
    total = len(plan)
    if params.prepare == "shared":
        if progress is not None and prepare_progress is not None:
            progress({"done": 0, "total": total, "preparing": True,
                      "label": "preparation (the stages before coarsening, shared by all runs)"})
        base, info = prepare_study_scene(sc, poll, prepare_progress)
        if info.get("cancelled"):
            outcome.cancelled = True
            return outcome
    else:
        base = sc
    _warm_up(base, plan)

    def add(row: dict) -> None:
        outcome.rows.append(row)
        if on_row is not None:
            on_row(len(outcome.rows) - 1, row)

    ref = None
    eps_runs: list[tuple[float, dict]] = []
    for k, (method, tol, dt, eps, role) in enumerate(plan):
        label = (f"{method} tol={tol:g}" if method != "euler" else f"euler dt={dt:g}")
        if eps is not None:
            label += f" epsilon={eps:g}"
        if progress is not None:
            progress({"done": k, "total": total, "label": label})
        integ = {"method": "pc2", "tol": tol} if method != "euler" else \
            {"method": "euler", "dt": dt}
        dense = role == "reference" or (role == "epsilon" and not eps_runs)
        if poll is not None and poll(force=True):
            outcome.cancelled = True
            return outcome
        variant = _variant(base, integ, eps)
        if method == "quasistatic":
            variant = _gas_stages_quasistatic(variant, tol)
        r = _run(variant, record_states=dense, should_stop=poll, run_progress=run_progress)
        if r["cancelled"]:
            outcome.cancelled = True
            return outcome
        if role == "reference":
            if not r["ok"]:
                raise RuntimeError(f"the reference run (pc2 tol={tol:g}) failed: {r['note']}")
            ref = r
        if role == "epsilon":
            eps_runs.append((eps, r, method))
            continue
        errs = relative_errors(ref, r, dt_star) if r["ok"] else {}
        add(_row(method, tol, dt, epsilon0, role, r, errs))
    if eps_runs:
        eref = eps_runs[0][1]
        qs_ref = eps_runs[0][2] == "quasistatic"
        rows = []
        for j, (eps, r, method) in enumerate(eps_runs):
            errs = {}
            if r["ok"] and eref["ok"]:
                errs = relative_errors(eref, r, dt_star)
            role = "epsilon_reference" if j == 0 else "epsilon"
            if not eref["ok"] and j:
                r = {**r, "note": (r["note"] + "; " if r["note"] else "") +
                     ("the quasistatic run failed" if qs_ref else
                      "the smallest-epsilon run failed")}
            rows.append(_row(method, eps_tol, None, eps, role, r, errs))
        # the observed order in epsilon of each measure, between consecutive epsilons
        # (largest first), in the notes
        cmp = [row for row in rows if row["role"] == "epsilon"][::-1]
        for col in ("err_mean_R", "err_N", "err_z"):
            orders = observed_order([(row["epsilon"], row[col]) for row in cmp])
            for row, p in zip(cmp, orders, strict=True):
                if math.isfinite(p):
                    row["note"] = (row["note"] + "; " if row["note"] else "") + \
                        f"order in epsilon ({col}) {p:.2f}"
        for row in rows:
            add(row)
    if progress is not None:
        progress({"done": total, "total": total, "label": "done"})
    return outcome


def accuracy_study(scene, tols: Sequence[float] | None = None,
                   dts: Sequence[float] | None = None, ref_tol: float | None = None,
                   epsilons: Sequence[float] | None = None,
                   progress: Callable[[dict], None] | None = None, *,
                   prepare: str = "shared", eps_tol: float | None = None,
                   epsilon_reference: str = "quasistatic",
                   should_stop: Callable[[], bool] | None = None,
                   on_row: Callable[[int, dict], None] | None = None,
                   run_progress: Callable[[dict], None] | None = None) -> list[dict]:
    """:func:`run_study` with the parameters as arguments (None: the default); returns the
    rows. Bad parameters raise :class:`.params.StudyParamsError` (a ValueError naming the
    field); a cancelled study raises :class:`StudyCancelled` (the rows finished so far have
    gone to ``on_row``)."""
    given = {"tols": tols, "dts": dts, "ref_tol": ref_tol, "prepare": prepare,
             "epsilons": list(epsilons) if epsilons else None,
             "epsilon_reference": epsilon_reference}
    params = StudyParams.parse({k: (list(v) if isinstance(v, tuple) else v)
                                for k, v in given.items() if v is not None})
    outcome = run_study(scene, params, progress=progress, eps_tol=eps_tol,
                        should_stop=should_stop, on_row=on_row, run_progress=run_progress)
    if outcome.cancelled:
        raise StudyCancelled("cancelled by request")
    return outcome.rows
