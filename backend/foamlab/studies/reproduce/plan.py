"""The study of ``foamlab reproduce``: the paper's runs (Khakalo et al. 2018) as sweeps.

Each :class:`SweepSpec` is a base scene (the paper preset, :func:`foamlab.scene.presets.
paper_scene`, at a size of its mode) and a grid in the format of :mod:`foamlab.studies.sweep`;
the command runs each one into ``DIR/sweeps/<name>/`` as ``foamlab sweep`` would.

Modes (:data:`MODES`):

- ``full``: the paper's sizes, four sweeps run in this order. ``main``: φ ∈ {0.86, 0.87,
  0.88, 0.90, 0.95} × seeds, N = 3000 until N < 300 or t* = 100, G* probes at the ages
  :data:`FULL_AGES`; ``gstar``: φ ∈ {0.875, 0.878} × seeds with the probes of ``main`` (with
  ``main``'s φ ≥ 0.88 these are the ages and φ of the τr collapse); ``fine``: φ = 0.870 …
  0.880 in steps of 0.001 × seeds, N = 3000 until t* = 1000 (N < 30 stops it earlier), no G*;
  ``quasistatic``: the ε → 0 limit beside the explicit ε = 1e-3 run at reduced size (N = 300,
  φ ∈ {0.88, 0.90}, seed 1, until t* = 20), because the quasistatic integrator costs more
  than the explicit one per unit t*, and more so at larger N (docs/benchmarks.md). The
  longest sweep (``fine``) comes after the two whose results most claims need.
- ``quick``: N = 400, φ ∈ {0.87, 0.878, 0.90, 0.95} × 2 seeds until N < 40 or t* = 100, G* at
  ages {1, 3, 10, 30}; no fine scan and no quasistatic runs.
- ``tiny``: a few seconds, for tests only (N = 60, ε = 1e-2, fast compression).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from foamlab.scene.presets import PAPER_PHIS, paper_scene

MODES = ("full", "quick", "tiny")
DEFAULT_SEEDS = {"full": 3, "quick": 2, "tiny": 2}
MAX_SEEDS = 50

FULL_AGES = [1, 2, 5, 10, 20, 50, 100]
QUICK_AGES = [1, 3, 10, 30]
FINE_PHIS = [round(0.870 + 0.001 * k, 3) for k in range(11)]
GSTAR_PHIS = [0.875, 0.878]
QUASISTATIC_PHIS = [0.88, 0.90]
QUICK_PHIS = [0.87, 0.878, 0.90, 0.95]


@dataclass(frozen=True)
class SweepSpec:
    """One sweep of the study: its ``name`` (folder ``sweeps/<name>``), what it is for
    (``purpose``), its ``base`` scene and its ``grid``."""

    name: str
    purpose: str
    base: dict
    grid: dict
    analyse: bool = True  # analysed with foamlab.analysis (grouped by phi)
    tags: dict = field(default_factory=dict)


def _base(n: int, *, n_below: int, t_star: float, ages: list | None, epsilon: float = 1e-3,
          fast: bool = False) -> dict:
    s = paper_scene(PAPER_PHIS[0], n=n, seed=1)
    s["name"] = f"paper protocol N={n}"
    s["physics"]["epsilon"] = epsilon
    s["stages"][2]["until"] = {"n_below": max(1, n_below), "t_star": t_star}
    if ages:
        s["probes"]["gstar"]["at_t_star"] = list(ages)
    else:
        s.pop("probes", None)
    if fast:  # tests only: the quick preset's compression and tolerances
        s["stages"][0]["compress"]["rate"] = 1.0
        s["stages"][1]["until"] = {"relaxed": {"rtol": 1e-5, "window": 200}}
        s["integrator"]["tol"] = 1e-5
        s["output"] = {"series_dt_star": 0.1, "snapshots": 10, "radius_pdf": {"bins": 20}}
        if s.get("probes"):
            s["probes"]["gstar"]["omega"] = {"min": 1e-3, "max": 10, "points": 12}
    return s


def seeds_list(count: int) -> list[int]:
    return list(range(1, count + 1))


def study_plan(mode: str, seeds: int | None = None) -> list[SweepSpec]:
    """The sweeps of ``mode`` (one of :data:`MODES`) with ``seeds`` seeds each (default
    :data:`DEFAULT_SEEDS`); raises ValueError naming the bad argument."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)} (got {mode!r})")
    count = DEFAULT_SEEDS[mode] if seeds is None else seeds
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_SEEDS:
        raise ValueError(f"--seeds must be a whole number from 1 to {MAX_SEEDS} (got {count!r})")
    sd = seeds_list(count)
    if mode == "tiny":
        base = _base(60, n_below=12, t_star=4, ages=[1, 3], epsilon=1e-2, fast=True)
        return [SweepSpec("main", "tiny test study (not the paper's sizes)", base,
                          {"phi": [0.88, 0.95], "seed": sd})]
    if mode == "quick":
        base = _base(400, n_below=40, t_star=100, ages=QUICK_AGES)
        return [SweepSpec("main", "φ scan at reduced N: α, τc, φc, z, PDF, G*, τr collapse",
                          base, {"phi": QUICK_PHIS, "seed": sd})]
    main = _base(3000, n_below=300, t_star=100, ages=FULL_AGES)
    fine = _base(3000, n_below=30, t_star=1000, ages=None)
    qs = _base(300, n_below=30, t_star=20, ages=None)
    return [
        SweepSpec("main", "the paper's φ scan: α, N and ⟨A⟩ scaling, τc, z, PDF, G*, τr",
                  main, {"phi": list(PAPER_PHIS), "seed": sd}),
        SweepSpec("gstar", "G* over age near φc (with main's φ ≥ 0.88: the τr collapse)",
                  main, {"phi": GSTAR_PHIS, "seed": sd}),
        SweepSpec("fine", "fine scan 0.870–0.880 to t* = 1000: when z crosses z_c, φc",
                  fine, {"phi": FINE_PHIS, "seed": sd}),
        SweepSpec("quasistatic", "explicit ε = 1e-3 beside the quasistatic limit (N = 300, "
                  "t* ≤ 20: the quasistatic integrator costs more per unit t* than the "
                  "explicit one, and more so at larger N)",
                  qs, {"phi": QUASISTATIC_PHIS, "integrator.method": ["pc2", "quasistatic"]},
                  analyse=True, tags={"by": "integrator.method"}),
    ]


def plan_document(mode: str, seeds: int, plan: list[SweepSpec]) -> dict:
    """What ``DIR/reproduce.json`` records of the plan (a rerun must match it to resume)."""
    return {"mode": mode, "seeds": seeds,
            "sweeps": [{"name": s.name, "purpose": s.purpose, "grid": copy.deepcopy(s.grid),
                        "base": copy.deepcopy(s.base)} for s in plan]}
