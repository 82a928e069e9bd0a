"""Checkpoints: everything a :class:`~foamlab.engine.simulation.Simulation` needs to continue
bit-identically, as npz bytes.

Layout (version 1): array ``meta`` holds a JSON document (counters, clocks, schedules, the
stage's :class:`~foamlab.engine.stages.StageClock` as ``stage_ctx``); the other arrays are the
state (``x, vol, rad, box, ids``), the pair list's (``nl_*``), the integrator's (``int_*``,
``pc2_*``) and the running stage's effect anchors (``effect{k}__{key}``).
"""

from __future__ import annotations

import io
import json

import numpy as np

from .stages import StageClock

CHECKPOINT_VERSION = 1


def save(sim, wall_s: float) -> bytes:
    """The checkpoint of ``sim`` now (``wall_s``: wall time spent so far, resumes included)."""
    st = sim.state
    arrays = {"x": st.x, "vol": st.vol, "rad": st.rad, "box": st.box, "ids": st.ids}
    arrays.update(sim.pairs.state_dict())
    arrays.update(sim.integrator.state_dict())
    effect_states = []
    if sim.clock is not None:
        effect_states = [e.state_dict() for e in sim.dyn.effects]
    meta = {
        "version": CHECKPOINT_VERSION, "tilt": st.tilt, "t": st.t, "t_gas0": sim.t_gas0,
        "stage_index": sim.stage_index,
        "stage_ctx": sim.clock.to_dict() if sim.clock is not None else None,
        "stage_reports": sim.stage_reports, "rows": sim.rows_emitted,
        "snapshots": sim.snapshots_emitted, "spectra": sim.spectra_emitted,
        **sim.outputs.state_dict(),
        "probe_index": sim.probes.taken, "removed": sim.removed,
        "r_in": sim.r_in, "row_step": sim.row_step, "wall": wall_s,
        "n_effects": len(effect_states),
    }
    for k, d in enumerate(effect_states):
        for key, val in d.items():
            arrays[f"effect{k}__{key}"] = np.asarray(val)
    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    return buf.getvalue()


def restore(sim, blob: bytes) -> list[dict]:
    """Load ``blob`` into ``sim`` (built from the same scene); returns the running stage's
    effect anchors, for its effects once they exist."""
    with np.load(io.BytesIO(blob)) as z:
        d = {k: z[k] for k in z.files}
    meta = json.loads(bytes(d.pop("meta")).decode())
    if meta.get("version") != CHECKPOINT_VERSION:
        raise ValueError("checkpoint: unsupported version")
    st = sim.state
    st.x, st.vol, st.rad, st.box = d["x"], d["vol"], d["rad"], d["box"]
    st.ids, st.tilt, st.t = d["ids"], float(meta["tilt"]), float(meta["t"])
    sim.set_r_in(float(meta["r_in"]))
    sim.pairs.load_state_dict(d)
    sim.integrator.load_state_dict(d, st)
    sim.t_gas0 = meta["t_gas0"]
    sim.stage_index = meta["stage_index"]
    ctx = meta["stage_ctx"]
    sim.clock = StageClock.from_dict(ctx) if ctx is not None else None
    sim.stage_reports = meta["stage_reports"]
    sim.rows_emitted, sim.snapshots_emitted = meta["rows"], meta["snapshots"]
    sim.spectra_emitted = meta["spectra"]
    sim.outputs.load_state_dict(meta)
    sim.probes.taken, sim.removed = meta["probe_index"], meta["removed"]
    sim.wall_before = meta["wall"]
    sim.row_step = meta["row_step"]
    states = []
    for k in range(meta["n_effects"]):
        prefix = f"effect{k}__"
        states.append({key[len(prefix):]: v for key, v in d.items() if key.startswith(prefix)})
    return states
