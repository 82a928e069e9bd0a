"""What accuracy costs in time: work–precision studies of a scene (SPEC §3).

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
  its last step at or before t* (a zero-order hold, exact up to one reference step). Nothing
  is interpolated: N(t*) is a step function, z(t*) jumps at contact changes and <R>(t*)
  jumps at every removal, so linear interpolation between rows a ``series_dt_star`` apart
  (or holding the last row before ``g``) would put an error of order 1/N into every
  comparison near a removal, whatever the tolerance.
- **Errors** are the largest relative deviation from the reference over those rows,
  ``max |a - a_ref| / |a_ref|``. N, z and (through the removals) <R> are discontinuous, so
  these errors are quantised: one removal happening on the other side of a comparison time
  costs 1/N, one contact 2/(N z). Two continuous measures are added: ``err_mean_R_same_N``
  (the <R> error over the rows where both runs have the same N) and ``dt_star_removal`` (the
  largest shift in t* of the time at which N first fell below n, over the levels n both runs
  reached; every run records its removal events, a step at a time).
- A run that fails (an unstable ``euler`` step size, the pc2 step floor, any exception) is
  recorded with NaN errors and a note; the study continues.

The function is free of CLI concerns (``foamlab accuracy`` is :mod:`foamlab.cli.accuracy`).
"""

from __future__ import annotations

import copy
import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

DEFAULT_TOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
DEFAULT_DTS = (0.3, 0.1, 0.03, 0.01)
DEFAULT_REF_TOL = 1e-10
ERROR_COLUMNS = ("err_mean_R", "err_N", "err_z")
EXTRA_ERROR_COLUMNS = ("err_mean_R_same_N", "dt_star_removal")
COLUMNS = ("method", "tol", "dt", "epsilon", "role", "wall_s", "steps", "rejected",
           "evaluations", "n_final", "t_star_end", "grid_points", "stop_reason", "ok",
           *ERROR_COLUMNS, *EXTRA_ERROR_COLUMNS, "note")


class StudyCancelled(Exception):
    """Raised out of :func:`accuracy_study` when its ``should_stop`` says so."""


def _stopper(should_stop: Callable[[], bool] | None, every: float = 0.05):
    """A poll that raises :class:`StudyCancelled` once ``should_stop()`` is true; it calls
    ``should_stop`` at most every ``every`` seconds (the runs poll after every step)."""
    if should_stop is None:
        return None
    last = [0.0]

    def poll() -> bool:
        now = time.perf_counter()
        if now - last[0] >= every:
            last[0] = now
            if should_stop():
                raise StudyCancelled("cancelled by request")
        return False

    return poll


# -- preparation ---------------------------------------------------------------------------
def _gas_stage_index(scene) -> int | None:
    from ...engine.effects import REGISTRY

    for k, st in enumerate(scene.stages):
        if any(getattr(REGISTRY[e], "exchanges_gas", False) for e in st.effects):
            return k
    return None


def study_scene_errors(scene) -> list[tuple[str, str]]:
    """Why a (valid) scene cannot be studied, as ``(field, reason)`` pairs; empty if it can."""
    errs = []
    if _gas_stage_index(scene) is None:
        errs.append(("stages", "the scene has no gas-exchanging stage to study"))
    if not scene.output.series_dt_star:
        errs.append(("output.series_dt_star", "the study compares series on a t* grid"))
    return errs


def prepare_study_scene(scene, should_stop: Callable[[], bool] | None = None
                        ) -> tuple[dict, dict]:
    """The scene the study's runs start from, and a description of the preparation.

    The stages before the first gas-exchanging stage run once (scene's own integrator); the
    returned scene has the prepared state as its explicit ``initial`` and only the remaining
    stages. ``<R_in>`` is unchanged (preparation moves no gas). Scenes without a preparation
    (or whose preparation leaves a sheared box) are returned as they are. ``should_stop``
    is polled between chunks of the preparation run (:class:`StudyCancelled` when true).
    """
    from ...engine.geometry import wrap_positions
    from ...engine.simulation import Simulation
    from ...scene import load_scene

    sc = load_scene(scene)
    data = sc.model_dump(mode="json")
    k = _gas_stage_index(sc)
    if not k:  # no gas stage, or it is the first stage: nothing to share
        return data, {"prepared": False, "wall_s": 0.0}
    prep = copy.deepcopy(data)
    prep["stages"] = data["stages"][:k]
    prep["probes"] = {}
    prep["output"] = {**data["output"], "snapshots": 0}
    sim = Simulation(load_scene(prep))
    t0 = time.perf_counter()
    poll = _stopper(should_stop)
    for fr in sim.frames(should_stop=poll):
        if fr.kind == "done" and not fr.data["ok"]:
            raise RuntimeError(f"preparation failed: {fr.data['message']}")
    wall = time.perf_counter() - t0
    st = sim.state
    if st.tilt != 0.0:
        return data, {"prepared": False, "wall_s": 0.0, "note": "sheared preparation"}
    out = copy.deepcopy(data)
    for key in ("n", "phi", "dim", "radius"):
        out.pop(key, None)
    out["initial"] = {"box": st.box.tolist(),
                      "positions": wrap_positions(st.x, st.box, 0.0).tolist(),
                      "radii": st.rad.tolist()}
    out["stages"] = data["stages"][k:]
    out["name"] = f"{data['name']} (prepared)"
    info = {"prepared": True, "wall_s": wall, "n": st.n,
            "stages": [s["stop"] for s in sim.stage_reports]}
    return out, info


# -- runs ----------------------------------------------------------------------------------
def _variant(base: dict, integrator: dict, epsilon: float | None = None) -> dict:
    sc = copy.deepcopy(base)
    sc["integrator"] = {**sc.get("integrator", {}), "dt": None, **integrator}
    if epsilon is not None:
        sc.setdefault("physics", {})["epsilon"] = float(epsilon)
    sc["probes"] = {}
    sc["output"] = {**sc.get("output", {}), "snapshots": 0, "radius_pdf": None}
    return sc


def _run(scene: dict, record_states: bool = False, poll: Callable[[], bool] | None = None,
         run_progress: Callable[[dict], None] | None = None) -> dict:
    """Run a scene; returns its series rows, removal events, summary and wall time, or the
    failure (``ok`` false, ``note`` says why).

    ``events`` lists ``(t*, N before, N after)`` for every step that removed bubbles.
    With ``record_states`` (a run that others are compared with), ``dense`` also holds
    ``t_star``, ``N``, ``mean_R``, ``z`` after every accepted step. ``poll`` (from
    :func:`_stopper`) runs after every step and raises :class:`StudyCancelled` to stop;
    ``run_progress`` gets the engine's progress frame data at most every 0.25 s.
    """
    from ...engine.observables import observe
    from ...engine.simulation import Simulation
    from ...scene import load_scene

    rows, dense, events, summary = [], [], [], {}
    t0 = last_tick = time.perf_counter()
    try:
        sim = Simulation(load_scene(scene))
        n_last = sim.state.n
        for fr in sim.frames(chunk_seconds=0.0):  # a progress frame after every step
            if fr.kind == "series":
                r = fr.data["row"]
                rows.append(r)
                if record_states:
                    dense.append((r["t_star"], r["N"], r["mean_R"], r["z"]))
            elif fr.kind == "progress":
                if poll is not None:
                    poll()
                if run_progress is not None:
                    now = time.perf_counter()
                    if now - last_tick >= 0.25:
                        last_tick = now
                        run_progress(fr.data)
                n = sim.state.n
                if n != n_last:
                    events.append((sim.t_star(), n_last, n))
                    n_last = n
                if record_states:
                    r = observe(sim.state, sim.pairs, sim.consts, sim.t_star())
                    dense.append((r["t_star"], r["N"], r["mean_R"], r["z"]))
            elif fr.kind == "done":
                summary = fr.data
    except StudyCancelled:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure becomes a recorded row
        return {"ok": False, "wall_s": time.perf_counter() - t0, "series": None,
                "dense": None, "events": None, "summary": {},
                "note": f"{type(exc).__name__}: {exc}"}
    wall = time.perf_counter() - t0
    keys = ("t_star", "N", "mean_R", "z")
    series = {k: np.array([r[k] for r in rows], dtype=float) for k in keys}
    finite = all(np.all(np.isfinite(v)) for v in series.values())
    out = {"wall_s": wall, "series": series, "events": events, "summary": summary,
           "dense": None, "note": summary.get("message") or ""}
    if record_states:
        d = np.array(dense, dtype=float).reshape(-1, 4)
        out["dense"] = {k: d[:, c] for c, k in enumerate(keys)}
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
    """The reference's state at the given t*: its last step at or before each (zero-order
    hold of the discrete trajectory, exact up to one reference step; nothing interpolated,
    so the step functions N(t*) and z(t*) and the jumps of <R> at removals stay sharp)."""
    idx = np.searchsorted(dense["t_star"], t_star, side="right") - 1
    idx = np.clip(idx, 0, dense["t_star"].size - 1)
    return {k: dense[k][idx] for k in ("N", "mean_R", "z")}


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


def accuracy_study(scene, tols: Sequence[float] = DEFAULT_TOLS,
                   dts: Sequence[float] = DEFAULT_DTS, ref_tol: float = DEFAULT_REF_TOL,
                   epsilons: Sequence[float] | None = None,
                   progress: Callable[[dict], None] | None = None, *,
                   prepare: str = "shared", eps_tol: float | None = None,
                   should_stop: Callable[[], bool] | None = None,
                   on_row: Callable[[int, dict], None] | None = None,
                   run_progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Work–precision study of ``scene`` (dict, JSON text or Scene); returns one dict per run.

    Runs: the reference (``pc2`` at ``ref_tol``, ``role = "reference"``, zero error by
    construction), ``pc2`` at each of ``tols``, ``euler`` at each of ``dts``, and, if
    ``epsilons`` is given, ``pc2`` at ``eps_tol`` (default: the smallest of ``tols``) for each
    epsilon; the epsilon runs are compared with the run at the smallest epsilon (the
    quasistatic proxy, ``role = "epsilon_reference"``) and show how far the scene's epsilon is
    from the quasistatic limit. Errors (columns ``err_mean_R``, ``err_N``, ``err_z``) are the
    largest relative deviations over the common t* grid (module docstring); failed runs have
    NaN errors and a ``note``. ``wall_s`` is the run's wall time (the shared preparation
    excluded). ``progress`` receives ``{"done", "total", "label"}`` before each run.

    For a service (all optional; without them the study runs as before):
    ``should_stop`` is polled during the preparation and after every step of every run
    (at most every 0.05 s); once it returns true the study raises :class:`StudyCancelled`
    (the rows finished so far have gone to ``on_row``). ``on_row(index, row)`` receives each
    row as soon as it is known: the reference and tol/dt rows after their run, the epsilon
    rows together at the end (they are compared with the smallest-epsilon run).
    ``run_progress`` receives the running run's engine progress data (``progress`` 0..1 of
    that run, ``t_star``, ``N``, ...) at most every 0.25 s.
    """
    from ...scene import load_scene

    tols = [float(t) for t in tols]
    dts = [float(d) for d in dts]
    eps_list = sorted({float(e) for e in epsilons}) if epsilons else []
    for name, vals in (("tols", tols), ("dts", dts), ("epsilons", eps_list),
                       ("ref_tol", [ref_tol])):
        if any(not (math.isfinite(v) and v > 0) for v in vals):
            raise ValueError(f"{name}: every value must be a positive number")
    if prepare not in ("shared", "each"):
        raise ValueError("prepare: 'shared' or 'each'")
    sc = load_scene(scene)
    for field, msg in study_scene_errors(sc):
        raise ValueError(f"{field}: {msg}")
    dt_star = sc.output.series_dt_star
    poll = _stopper(should_stop)
    if prepare == "shared":
        base, _info = prepare_study_scene(sc, should_stop)
    else:
        base = sc.model_dump(mode="json")
    epsilon0 = float(sc.physics.epsilon)
    eps_tol = float(eps_tol) if eps_tol is not None else min(tols + [sc.integrator.tol])

    plan = [("pc2", ref_tol, None, None, "reference")]
    plan += [("pc2", t, None, None, "tol") for t in tols]
    plan += [("euler", None, d, None, "dt") for d in dts]
    plan += [("pc2", eps_tol, None, e, "epsilon") for e in eps_list]
    total = len(plan)

    # warm-up (loads the compiled kernels), so the first timed run is not penalised
    warm = _variant(base, {"method": "pc2", "tol": sc.integrator.tol})
    for st in warm["stages"]:
        st["until"] = {"steps": 5}
    _run(warm, poll=poll)

    rows: list[dict] = []

    def add(row: dict) -> None:
        rows.append(row)
        if on_row is not None:
            on_row(len(rows) - 1, row)

    ref = None
    eps_runs: list[tuple[float, dict]] = []
    for k, (method, tol, dt, eps, role) in enumerate(plan):
        label = (f"{method} tol={tol:g}" if method == "pc2" else f"euler dt={dt:g}")
        if eps is not None:
            label += f" epsilon={eps:g}"
        if progress is not None:
            progress({"done": k, "total": total, "label": label})
        integ = {"method": method, "tol": tol} if method == "pc2" else \
            {"method": "euler", "dt": dt}
        dense = role == "reference" or (role == "epsilon" and not eps_runs)
        r = _run(_variant(base, integ, eps), record_states=dense, poll=poll,
                 run_progress=run_progress)
        if role == "reference":
            if not r["ok"]:
                raise RuntimeError(f"the reference run (pc2 tol={ref_tol:g}) failed: {r['note']}")
            ref = r
        if role == "epsilon":
            eps_runs.append((eps, r))
            continue
        errs = relative_errors(ref, r, dt_star) if r["ok"] else {}
        add(_row(method, tol, dt, epsilon0, role, r, errs))
    if eps_runs:
        eref = eps_runs[0][1]
        for j, (eps, r) in enumerate(eps_runs):
            errs = {}
            if r["ok"] and eref["ok"]:
                errs = relative_errors(eref, r, dt_star)
            role = "epsilon_reference" if j == 0 else "epsilon"
            if not eref["ok"] and j:
                r = {**r, "note": (r["note"] + "; " if r["note"] else "") +
                     "the smallest-epsilon run failed"}
            add(_row("pc2", eps_tol, None, eps, role, r, errs))
    if progress is not None:
        progress({"done": total, "total": total, "label": "done"})
    return rows


# -- outputs -------------------------------------------------------------------------------
def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in COLUMNS})


def figure(rows: list[dict], title: str = "work–precision"):
    """Plotly figure: error versus wall time (log–log), one panel per measure (the three
    quantised series errors and the removal-time shift). Zero errors cannot be shown on a
    log axis and are left out (the CSV has them)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    panels = [("err_mean_R", "⟨R⟩(t*): max relative error"),
              ("err_N", "N(t*): max relative error"),
              ("err_z", "z(t*): max relative error"),
              ("dt_star_removal", "removal times: max shift in t*")]
    fig = make_subplots(rows=1, cols=len(panels), subplot_titles=[t for _, t in panels],
                        horizontal_spacing=0.05)
    groups = [("pc2 (tol)", "tol", "tol", "#1f77b4", "circle"),
              ("euler (dt)", "dt", "dt", "#d62728", "square"),
              ("ε (vs smallest ε)", "epsilon", "epsilon", "#2ca02c", "diamond")]
    for k, (col, _) in enumerate(panels):
        for name, role, key, color, symbol in groups:
            sel = [r for r in rows if r["role"] == role and r["ok"]
                   and r.get(col) is not None and np.isfinite(r[col]) and r[col] > 0]
            if not sel:
                continue
            fig.add_trace(go.Scatter(
                x=[r["wall_s"] for r in sel], y=[r[col] for r in sel],
                mode="lines+markers+text", name=name, legendgroup=name, showlegend=(k == 0),
                line={"color": color}, marker={"symbol": symbol, "size": 8},
                text=[f"{r[key]:g}" for r in sel], textposition="top center",
                textfont={"size": 9},
                hovertemplate=f"{key}=%{{text}}<br>wall %{{x:.3g}} s<br>%{{y:.3g}}"
                              "<extra></extra>"), row=1, col=k + 1)
        fig.update_xaxes(type="log", title_text="wall time [s]", row=1, col=k + 1)
        fig.update_yaxes(type="log", exponentformat="power", row=1, col=k + 1)
    fig.update_layout(title=title, width=1500, height=480, template="plotly_white",
                      legend={"orientation": "h", "y": -0.22}, font={"size": 11})
    return fig


def write_figure(rows: list[dict], path: Path, title: str) -> None:
    figure(rows, title).write_html(str(path), include_plotlyjs=True, full_html=True)
