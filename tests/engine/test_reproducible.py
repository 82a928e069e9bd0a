"""Bit-identical results whatever the chunking, output cadence, probes or a resume from a
checkpoint (sweeps on other executors rely on this)."""

import numpy as np

import foamlab
from foamlab.runner import stream


def scene(**output):
    out = {"series_dt_star": 0.5, "snapshots": 4}
    out.update(output)
    return {"n": 120, "phi": 0.9, "seed": 11, "physics": {"epsilon": 0.02},
            "integrator": {"method": "pc2", "tol": 1e-5},
            "stages": [
                {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.5, "rate": 2}},
                {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-5, "window": 50}}},
                {"effects": ["elastic", "gas_film"], "until": {"t_star": 6}},
            ],
            "output": out}


def frames(sc, **kw):
    return [f for f in stream(sc, **kw) if f.kind in ("series", "snapshot", "done")]


def same_rows(a, b):
    ra = [f.data["row"] for f in a if f.kind == "series"]
    rb = [f.data["row"] for f in b if f.kind == "series"]
    return ra == rb and len(ra) > 5


def test_same_seed_same_bits_whatever_the_chunking():
    a = frames(scene(), chunk_seconds=0.0)  # yield after every step
    b = frames(scene(), chunk_seconds=1e9)  # never
    assert same_rows(a, b)
    fa = a[-2].data if a[-2].kind == "snapshot" else None
    fb = b[-2].data if b[-2].kind == "snapshot" else None
    assert fa is not None and np.array_equal(fa["positions"], fb["positions"])


def test_output_cadence_does_not_change_the_trajectory():
    coarse = foamlab.run(scene(series_dt_star=1.0))
    fine = foamlab.run(scene(series_dt_star=0.25))
    # every coarse row is the first state at or after a multiple of 1.0: the fine run has it
    for i, ts in enumerate(coarse.series["t_star"]):
        j = np.flatnonzero(fine.series["t"] == coarse.series["t"][i])
        assert j.size == 1, ts
        for col in ("N", "mean_R", "z", "energy", "total_gas"):
            assert fine.series[col][j[0]] == coarse.series[col][i]


def test_different_seed_gives_a_different_foam():
    a = foamlab.run(scene())
    sc = scene()
    sc["seed"] = 12
    b = foamlab.run(sc)
    assert not np.array_equal(a.series["mean_R"], b.series["mean_R"])


def test_resume_from_checkpoint_continues_bit_identically():
    full = [f for f in stream(scene(), chunk_seconds=0.0) if f.kind != "progress"]
    half = full[-1].data["integrator"]["accepted"] // 2
    # the stream's checkpoint frame after the middle step (one after every step; the stream
    # is left there)
    steps, blob = 0, None
    for f in stream(scene(), chunk_seconds=0.0, checkpoint_every=0.0):
        if f.kind == "progress":
            steps = f.data["steps"]
        elif f.kind == "checkpoint" and steps >= half:
            blob = f.data["blob"]
            break
    assert blob is not None and half > 3
    resumed = [f for f in stream(scene(), resume=blob, chunk_seconds=0.0)
               if f.kind not in ("progress", "checkpoint")]
    rows_full = [f.data for f in full if f.kind == "series"]
    rows_res = [f.data for f in resumed if f.kind == "series"]
    assert rows_res, "the resumed run produced rows"
    k = rows_res[0]["index"]
    assert rows_full[k:] == rows_res
    snaps_full = {f.data["index"]: f.data for f in full if f.kind == "snapshot"}
    for f in resumed:
        if f.kind == "snapshot":
            assert np.array_equal(f.data["positions"], snaps_full[f.data["index"]]["positions"])
    done = [f for f in resumed if f.kind == "done"][0].data
    assert done["resumed"] and done["stop_reason"] == "completed"
