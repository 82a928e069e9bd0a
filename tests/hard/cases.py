"""Hard cases: scene builders and the invariants every run must keep.

Each builder returns a scene dict (docs/model.md §5). :func:`run_checked` runs a scene and checks,
after every accepted step (a progress frame per step): no NaN or inf anywhere in the state,
no non-positive gas volume, total gas conserved to 1e-10 relative (removals included), and at
the end a clean stop — completed, or the documented ``bubble_too_large`` / ``step_floor``
stops with their message (never a crash or a silent stall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from foamlab.engine.simulation import Simulation
from foamlab.scene import load_scene

GAS_RTOL = 1e-10
R0 = 0.006  # the paper's <R_in>


@dataclass
class Outcome:
    sim: Simulation
    summary: dict
    rows: list[dict] = field(default_factory=list)
    gas0: float = 0.0
    checked_states: int = 0
    max_gas_drift: float = 0.0

    @property
    def state(self):
        return self.sim.state

    def series(self, col: str) -> np.ndarray:
        return np.array([r[col] for r in self.rows], dtype=float)


def check_state(st, gas0: float) -> float:
    """Assert the state's invariants; returns the relative total-gas drift."""
    assert np.all(np.isfinite(st.x)), "non-finite position"
    assert np.all(np.isfinite(st.vol)) and np.all(np.isfinite(st.rad)), "non-finite volume"
    assert np.all(np.isfinite(st.box)) and math.isfinite(st.t), "non-finite box or time"
    if st.n:
        assert float(st.vol.min()) > 0.0, f"non-positive gas volume {st.vol.min():.3g}"
        assert float(st.rad.min()) > 0.0, "zero radius left in the foam"
    drift = abs(float(st.vol.sum()) - gas0) / gas0
    assert drift <= GAS_RTOL, f"total gas drifted by {drift:.3g} (relative)"
    return drift


def run_checked(scene: dict, *, every_step: bool = True, allow=("completed",)) -> Outcome:
    """Run ``scene``, checking the invariants after every step (or every chunk)."""
    sim = Simulation(load_scene(scene))
    gas0 = float(sim.state.vol.sum())
    out = Outcome(sim, {}, gas0=gas0)
    for fr in sim.frames(chunk_seconds=0.0 if every_step else 0.25):
        if fr.kind in ("progress", "series"):
            out.max_gas_drift = max(out.max_gas_drift, check_state(sim.state, gas0))
            out.checked_states += 1
        if fr.kind == "series":
            out.rows.append(fr.data["row"])
        elif fr.kind == "done":
            out.summary = fr.data
    s = out.summary
    assert s["stop_reason"] in allow, (s["stop_reason"], s["message"])
    if s["stop_reason"] in ("bubble_too_large", "step_floor"):
        assert s["message"], "a stop before the end must say why"
    for r in out.rows:
        for k, v in r.items():
            assert math.isfinite(v), f"series column {k} is {v}"
    return out


def explicit(box, positions, radii, stages, epsilon=1e-2, integrator=None, **extra) -> dict:
    sc = {
        "name": extra.pop("name", "hard case"),
        "initial": {"box": [float(b) for b in box],
                    "positions": np.asarray(positions, dtype=float).tolist(),
                    "radii": [float(r) for r in radii]},
        "physics": {"epsilon": epsilon, "r_min": 0.1},
        "integrator": integrator or {"method": "pc2", "tol": 1e-6},
        "stages": stages,
        "output": {"series_dt_star": 0.05, "series_dt": 1.0, "snapshots": 0},
    }
    sc.update(extra)
    return sc


def generated(dim, n, phi, stages, epsilon=1e-2, seed=1, cv=0.21, integrator=None,
              **extra) -> dict:
    sc = {
        "name": extra.pop("name", "hard case"), "seed": seed, "dim": dim, "n": n, "phi": phi,
        "radius": {"mean": R0, "cv": cv},
        "physics": {"epsilon": epsilon, "r_min": 0.1},
        "integrator": integrator or {"method": "pc2", "tol": 1e-6},
        "stages": stages,
        "output": {"series_dt_star": 0.05, "series_dt": 1.0, "snapshots": 0},
    }
    sc.update(extra)
    return sc


def compress_relax(rate=1.0, window=300, max_steps=200_000) -> list[dict]:
    """The paper's preparation (shortened): compress from phi 0.45, then relax."""
    return [
        {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": rate}},
        {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": window},
                                           "steps": max_steps}},
    ]


def coarsen(n_below=None, t_star=None, steps=200_000) -> dict:
    until = {"steps": steps}
    if n_below is not None:
        until["n_below"] = n_below
    if t_star is not None:
        until["t_star"] = t_star
    return {"effects": ["elastic", "gas_film"], "until": until}


def hex_lattice(nx: int, ny: int, radius: float, phi: float):
    """A triangular lattice of equal disks at gas fraction phi: (box, positions)."""
    assert ny % 2 == 0
    area = math.pi * radius**2
    a = math.sqrt(2.0 * area / (math.sqrt(3.0) * phi))  # cell area sqrt(3)/2 a^2 per disk
    pos = [((i + 0.5 * (j % 2)) * a, (j + 0.5) * a * math.sqrt(3.0) / 2.0)
           for j in range(ny) for i in range(nx)]
    box = [nx * a, ny * a * math.sqrt(3.0) / 2.0]
    return box, np.array(pos)


def fcc_lattice(k: int, radius: float, phi: float):
    """An fcc lattice of equal spheres (k^3 cubic cells, 4 per cell) at gas fraction phi."""
    vol = 4.0 / 3.0 * math.pi * radius**3
    a = (4.0 * vol / phi) ** (1.0 / 3.0)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) + 0.25
    cells = np.array([[i, j, m] for i in range(k) for j in range(k) for m in range(k)])
    pos = (cells[:, None, :] + basis[None, :, :]).reshape(-1, 3) * a
    return [k * a] * 3, pos
