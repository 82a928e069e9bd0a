"""Named scenes: the paper's (Khakalo et al. 2018) and a quick one."""

from __future__ import annotations

import copy

PAPER_PHIS = (0.86, 0.87, 0.88, 0.90, 0.95)


def paper_scene(phi: float, n: int = 3000, seed: int = 1) -> dict:
    """The paper's protocol (docs/model.md): place at phi=0.45, compress, relax, coarsen to
    N<300."""
    return {
        "name": f"paper phi={phi:.2f}",
        "seed": seed,
        "dim": 2,
        "n": n,
        "phi": phi,
        "radius": {"mean": 0.006, "cv": 0.21},
        "physics": {"epsilon": 1e-3, "r_min": 0.1},
        "integrator": {"method": "pc2", "tol": 1e-6},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 0.01}},
            {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 1000}}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": max(n // 10, 1),
                                                           "t_star": 1000}},
        ],
        "probes": {"gstar": {"at_t_star": [1, 3, 10, 30], "damping": "contact",
                             "omega": {"min": 1e-5, "max": 10, "points": 40}}},
        "output": {"series_dt_star": 0.1, "snapshots": 50, "radius_pdf": {"bins": 40}},
    }


def quick_scene() -> dict:
    """A small 2D foam that coarsens in seconds: for trying things out."""
    return {
        "name": "quick",
        "seed": 1,
        "dim": 2,
        "n": 300,
        "phi": 0.9,
        "radius": {"mean": 0.006, "cv": 0.21},
        "physics": {"epsilon": 1e-2, "r_min": 0.1},
        "integrator": {"method": "pc2", "tol": 1e-5},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-5, "window": 200}}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": 100, "t_star": 50}},
        ],
        "probes": {"gstar": {"at_t_star": [1, 5], "damping": "contact",
                             "omega": {"min": 1e-4, "max": 10, "points": 30}}},
        "output": {"series_dt_star": 0.1, "snapshots": 20, "radius_pdf": {"bins": 30}},
    }


def quick_3d_scene() -> dict:
    s = quick_scene()
    s.update(name="quick 3D", dim=3, n=400, phi=0.75)
    s["stages"][2]["until"] = {"n_below": 150, "t_star": 50}
    return s


PRESETS: dict[str, dict] = {
    **{f"paper-phi-{phi:.2f}": paper_scene(phi) for phi in PAPER_PHIS},
    "quick": quick_scene(),
    "quick-3d": quick_3d_scene(),
}


# Wall time of `foamlab run --preset NAME` (numba cache warm), on a 2-core Xeon @ 2.60 GHz
# shared with other jobs (docs/benchmarks.md): the small ones measured (quick 3.7-4.1 s,
# quick-3d 5.6-7.3 s, interpreter start included; quick-3d stops at the box limit); the paper
# ones estimated from the φ = 0.90 preset's 68.9 s without G* probes (docs/benchmarks.md)
# plus its four G* probes at N ≤ 3000.
EXPECTED_RUN_TIME = {
    **{f"paper-phi-{phi:.2f}": "~1-2 min (estimate)" for phi in PAPER_PHIS},
    "quick": "~4 s",
    "quick-3d": "~7 s",
}


def describe(name: str) -> dict:
    """What ``foamlab presets`` lists of a preset: its ``name``, ``title`` (the scene's
    name), ``dim``, ``n``, ``phi`` and ``expected_run_time`` (text)."""
    sc = PRESETS[name]
    return {"name": name, "title": sc["name"], "dim": sc["dim"], "n": sc["n"],
            "phi": sc["phi"], "expected_run_time": EXPECTED_RUN_TIME.get(name, "?")}


def get_preset(name: str) -> dict:
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return copy.deepcopy(PRESETS[name])
