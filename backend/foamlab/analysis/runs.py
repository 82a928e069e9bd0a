"""The analysis of several runs: :func:`analyse_runs` (groups by a scene field, seeds as
mean ± standard error, the fits across groups) and :func:`analyse_folder` (a run folder or a
sweep folder). docs/analysis.md describes every field."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import fits
from .fits import nofit
from .run import SCHEMA, analyse_run, trusted_tau_r
from .rundata import RunData, RunFolderError, as_run, scene_value

BOOTSTRAP = 200  # resamples of the seeds for the φc/β bootstrap


def seed_mean(values: list[float | None], errors: list[float | None] | None = None) -> dict:
    """Seeds combined: the mean of the finite values and its standard error (std with
    ddof=1 over √n); with one value, that value's own error (if given). ``n`` counts the
    values used, ``n_missing`` the null ones."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    out = {"n": len(v), "n_missing": len(values) - len(v)}
    if not v:
        return {"value": None, "stderr": None, **out, "reason": "no run gave a value"}
    if len(v) == 1:
        e = None
        if errors is not None:
            e = next((err for x, err in zip(values, errors, strict=True)
                      if x is not None and math.isfinite(x)), None)
        return {"value": v[0], "stderr": e, **out, "combined": "one seed: its own error",
                "reason": None}
    return {"value": float(np.mean(v)), "stderr": float(np.std(v, ddof=1) / math.sqrt(len(v))),
            **out, "combined": "mean ± standard error over seeds", "reason": None}


def _group_key(v):
    if isinstance(v, float):
        return round(v, 12)
    return json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else v


def _val(d: dict | None, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _flat(d, prefix: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.update(_flat(v, f"{prefix[:-1]}[{i}]."))
    else:
        out[prefix[:-1]] = d
    return out


def _normalised(scenes: list[dict]) -> list[dict]:
    """The scenes as the current schema reads them (defaults filled in), so that a run
    written before a field existed does not differ from a newer one in that field's default;
    the stored dicts themselves when any of them no longer validates."""
    from ..scene import load_scene

    try:
        return [load_scene(s, max_n=10**9).model_dump(mode="json") for s in scenes]
    except (ValueError, TypeError):
        return scenes


def differs_in(scenes: list[dict], ignore: tuple[str, ...]) -> list[str]:
    """The scene fields (dotted) whose values differ among ``scenes`` read through the current
    schema, except ``ignore`` and ``name``: what a group mixes besides its seeds."""
    flats = [_flat(s) for s in _normalised(scenes)]
    keys = set().union(*flats) if flats else set()
    return sorted(k for k in keys if k not in (*ignore, "name")
                  and len({json.dumps(f.get(k), sort_keys=True) for f in flats}) > 1)


def _bootstrap_divergence(groups: list[dict], crit: str, rng) -> dict | None:
    """Resample the seeds of each group (with replacement), refit; the standard deviation
    of φc and β over the resamples that fit. None unless every group has ≥ 2 seeds."""
    per = []
    for g in groups:
        vals = [v for v in g["_tau_c"][crit] if v is not None]
        if g["key"] is None or not isinstance(g["key"], int | float):
            return None
        per.append((float(g["key"]), vals))
    per = [(p, v) for p, v in per if v]
    if len(per) < 4 or any(len(v) < 2 for _, v in per):
        return None
    pcs, bs = [], []
    for _ in range(BOOTSTRAP):
        phi = [p for p, _ in per]
        tau = [float(np.mean(rng.choice(v, size=len(v), replace=True))) for _, v in per]
        f = fits.fit_divergence(phi, tau)
        if f["phi_c"]["value"] is not None:
            pcs.append(f["phi_c"]["value"])
            bs.append(f["beta"]["value"])
    if len(pcs) < BOOTSTRAP // 2:
        return {"n": len(pcs), "phi_c_stderr": None, "beta_stderr": None}
    return {"n": len(pcs), "phi_c_stderr": float(np.std(pcs, ddof=1)),
            "beta_stderr": float(np.std(bs, ddof=1))}


def analyse_runs(runs_or_paths, by: str = "phi", *, phi_c: float | None = None,
                 **opts) -> dict:
    """Analyse every run, group them by the scene field ``by`` (dotted path allowed) and
    combine the seeds of a group as mean ± standard error; across groups (numeric ``by``)
    fit τc ∝ (φ − φc)^(−β) for both τc criteria and the τr collapse exponent ``a``
    (Δφ = φ − φc with the given ``phi_c``, else the fitted φc of the ⟨R⟩/R_in = 2
    criterion). ``opts`` go to :func:`analyse_run`."""
    runs: list[RunData] = [as_run(r) for r in runs_or_paths]
    analyses = [analyse_run(r, **opts) for r in runs]
    groups: dict = {}
    for r, a in zip(runs, analyses, strict=True):
        groups.setdefault(_group_key(scene_value(r.scene, by)), []).append((r, a))
    out_groups = []
    for key in sorted(groups, key=lambda k: (k is None, k if isinstance(k, int | float)
                                             else str(k))):
        members = groups[key]
        an = [a for _, a in members]
        g = {"key": key, by: key, "n_runs": len(members),
             "seeds": [a["seed"] for a in an], "runs": [a["path"] or a["name"] for a in an],
             "differs_in": differs_in([r.scene for r, _ in members], ("seed", by))}
        g["alpha"] = seed_mean([_val(a, "alpha", "value") for a in an],
                               [_val(a, "alpha", "stderr") for a in an])
        g["alpha_A"] = seed_mean([_val(a, "consistency", "alpha_A", "value") for a in an],
                                 [_val(a, "consistency", "alpha_A", "stderr") for a in an])
        g["alpha_N"] = seed_mean([_val(a, "consistency", "alpha_N", "value") for a in an],
                                 [_val(a, "consistency", "alpha_N", "stderr") for a in an])
        g["_tau_c"] = {c: [_val(a, "tau_c", c, "value") for a in an] for c in ("R2", "N_half")}
        g["tau_c"] = {c: seed_mean(v) for c, v in g["_tau_c"].items()}
        fb = [_val(a, "z", "first_below") for a in an]
        g["z"] = {"z_c": _val(an[0], "z", "z_c"),
                  "runs_below": sum(v is not None for v in fb),
                  "runs_returning": sum(bool(_val(a, "z", "returns_above")) for a in an),
                  "first_below": seed_mean(fb),
                  "fraction_below": seed_mean([_val(a, "z", "fraction_below") for a in an]),
                  "z_min": seed_mean([_val(a, "z", "z_min") for a in an])}
        g["ks"] = seed_mean([_val(a, "radius_pdf", "ks", "value") for a in an])
        g["small_fraction"] = seed_mean([_val(a, "radius_pdf", "small_fraction_window",
                                              "value") for a in an])
        pts, excl = [], {}
        for r, _ in members:
            used, counts = trusted_tau_r(r.gstar, r.epsilon)
            pts += [(u["t_star"], u["tau_r_t_star"] or u["tau_r"]) for u in used]
            for k2, v in counts.items():
                excl[k2] = excl.get(k2, 0) + v
        g["tau_r"] = {"points": [{"t_star": t, "tau_r": tr} for t, tr in sorted(pts)],
                      "excluded": excl}
        out_groups.append(g)
    numeric = all(isinstance(g["key"], int | float) and not isinstance(g["key"], bool)
                  for g in out_groups)
    across: dict = {"by": by}
    if numeric and out_groups:
        rng = np.random.default_rng(0)
        div = {}
        for crit in ("R2", "N_half"):
            ph = [float(g["key"]) for g in out_groups]
            tv = [g["tau_c"][crit]["value"] for g in out_groups]
            te = [g["tau_c"][crit]["stderr"] for g in out_groups]
            f = fits.fit_divergence(ph, tv, te)
            f["bootstrap"] = _bootstrap_divergence(out_groups, crit, rng)
            div[crit] = f
        across["tau_c_divergence"] = div
        pc = phi_c if phi_c is not None else div["R2"]["phi_c"]["value"]
        across["alpha_by_group"] = [{by: g["key"], **{k: g["alpha"][k] for k in
                                                      ("value", "stderr", "n")}}
                                    for g in out_groups]
        if pc is None:
            across["tau_r_collapse"] = nofit("no φc (give phi_c, or a τc fit is needed)")
        else:
            keyed = [(float(g["key"]), [a for _, a in groups[g["key"]]]) for g in out_groups]
            col = tau_r_collapse(keyed, pc, rng_seed=0)
            col["phi_c_source"] = "given" if phi_c is not None else "fit (R2 criterion)"
            across["tau_r_collapse"] = col
    else:
        across["reason"] = f"the groups of {by!r} are not all numbers: no fits across them"
    for g in out_groups:
        g.pop("_tau_c")
    return {"schema": SCHEMA, "kind": "runs", "by": by, "n_runs": len(runs),
            "groups": out_groups, "across": across, "runs": analyses}


def _collapse_groups(keyed, pc: float, after_induction: bool) -> list:
    out = []
    for key, ans in keyed:
        t, tau = [], []
        for a in ans:
            start = None
            if after_induction:
                w = _val(a, "alpha", "window")
                if not w:
                    continue  # no α window: no end of the induction period to cut at
                start = float(w[0])
            for rec in _val(a, "tau_r", "records") or []:
                if start is None or rec["t_star"] >= start:
                    t.append(rec["t_star"])
                    tau.append(rec.get("tau_r_t_star") or rec["tau_r"])
        out.append((key - pc, t, tau))
    return out


def tau_r_collapse(keyed: list[tuple[float, list[dict]]], phi_c: float, *,
                   after_induction: bool = False, n_boot: int = BOOTSTRAP,
                   rng_seed: int = 0) -> dict:
    """The τr collapse exponent (:func:`fits.collapse_exponent`, docs/analysis.md) over the
    trusted τr records of run analyses grouped by φ (``keyed``: ``[(phi, [analysis, …])]``),
    Δφ = φ − ``phi_c``. ``after_induction``: only the records at or after the start of their
    run's α window (runs without one are left out). ``bootstrap``: the runs of each φ
    resampled with replacement ``n_boot`` times (grid minimum, step 0.01): the standard
    deviation of ``a`` and its 2.5–97.5 % range, an error that, unlike the fit's, does not
    treat the ages of one run as independent."""
    col = fits.collapse_exponent(_collapse_groups(keyed, phi_c, after_induction))
    col["phi_c"] = phi_c
    col["records"] = "after the start of each run's α window" if after_induction else "all ages"
    boot = None
    if col.get("value") is not None and n_boot > 0:
        rng = np.random.default_rng(rng_seed)
        vals = []
        for _ in range(n_boot):
            res = [(k, [ans[i] for i in rng.integers(0, len(ans), len(ans))] if ans else [])
                   for k, ans in keyed]
            v = fits.collapse_exponent(_collapse_groups(res, phi_c, after_induction),
                                       refine=False).get("value")
            if v is not None:
                vals.append(v)
        if len(vals) >= max(2, n_boot // 2):
            boot = {"n": len(vals), "stderr": float(np.std(vals, ddof=1)),
                    "ci95": [float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))]}
        else:
            boot = {"n": len(vals), "stderr": None, "ci95": None}
    col["bootstrap"] = boot
    return col


SWEEP_JSON = "sweep.json"


def sweep_points(path: Path) -> list[Path]:
    """The point folders of a sweep folder that hold a run (``points/*/series.csv``)."""
    pts = path / "points"
    return sorted(p for p in pts.iterdir() if (p / "series.csv").is_file()) \
        if pts.is_dir() else []


def _sweep_by(doc: dict) -> str:
    grid = doc.get("grid") or {}
    fields = [k for k in grid if k != "zip"]
    if isinstance(grid.get("zip"), dict):
        fields += list(grid["zip"])
    if "phi" in fields:
        return "phi"
    rest = [f for f in fields if f != "seed"]
    return rest[0] if rest else "phi"


def analyse_folder(path, **opts) -> dict:
    """A run folder (``series.csv``) → :func:`analyse_run`; a sweep folder (``sweep.json``
    and ``points/``) → :func:`analyse_runs` over its points, grouped by ``phi`` if the grid
    has it (else its first field other than ``seed``; ``by=`` overrides); a folder of run
    folders (or a sweep's ``points/`` before its ``sweep.json`` is written) →
    :func:`analyse_runs` over its finished runs (those with ``summary.json``; the others are
    listed under ``unfinished``), grouped by ``phi`` unless ``by=`` says otherwise. Raises
    :class:`~foamlab.io.rundir.RunFolderError` (a ``ValueError``) for a folder that is
    neither."""
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path} is not a folder")
    if (path / SWEEP_JSON).is_file():
        try:
            doc = json.loads((path / SWEEP_JSON).read_text())
        except json.JSONDecodeError as exc:
            raise RunFolderError(f"{path / SWEEP_JSON}: not valid JSON ({exc.msg})") from None
        pts = sweep_points(path)
        if not pts:
            raise RunFolderError(f"{path} has {SWEEP_JSON} but no point folder with "
                                 "series.csv under points/")
        by = opts.pop("by", None) or _sweep_by(doc if isinstance(doc, dict) else {})
        out = analyse_runs(pts, by=by, **opts)
        out["kind"] = "sweep"
        out["path"] = str(path)
        return out
    if (path / "series.csv").is_file():
        opts.pop("by", None)
        return analyse_run(path, **opts)
    # a folder of run folders, or a sweep still running (points/ before its sweep.json):
    # the finished runs (summary.json written last), the unfinished ones counted
    root = path / "points" if (path / "points").is_dir() else path
    found = sorted(p for p in root.iterdir() if p.is_dir() and (p / "series.csv").is_file())
    done = [p for p in found if (p / "summary.json").is_file()]
    if done:
        out = analyse_runs(done, by=opts.pop("by", None) or "phi", **opts)
        out["kind"] = "folder"
        out["path"] = str(path)
        out["unfinished"] = [p.name for p in found if p not in done]
        return out
    if found:
        raise RunFolderError(f"{path} holds {len(found)} run folder(s) but none has finished "
                             "(no summary.json yet)")
    raise RunFolderError(f"{path} is neither a run folder (series.csv), a sweep folder "
                         f"({SWEEP_JSON} with points/) nor a folder of run folders")
