"""Local relaxation of the quasistatic equilibration (``integrator.quasistatic.local_hops``,
docs/engine.md "Quasistatic coarsening"): a rearrangement relaxed on the bubbles near it, the
others held fixed, then Newton on the whole foam, ends in the minimum the flow of the whole
foam reaches, with every force below ftol."""

import numpy as np
import pytest

from foamlab.engine import quasistatic as qm
from foamlab.engine.effects.elastic import elastic_forces
from foamlab.engine.neighbors import PairList
from foamlab.engine.simulation import Simulation
from foamlab.runner import stream
from foamlab.scene import SceneError, load_scene

from .helpers import checkpoint_after
from .test_quasistatic import protocol
from .test_quasistatic_flow import jammed_state, loaded_contacts


def largest_force(x, rad, box, f0):
    """max |F_i| / F0 over every bubble, on a fresh pair list (independent of the solver's)."""
    pl = PairList(0.2 * float(rad.mean()))
    pl.build(x, rad, box, 0.0)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    f = np.zeros_like(x)
    elastic_forces(r, d, s, pl.pi, pl.pj, f0, f)
    return float(np.sqrt((f ** 2).sum(axis=1)).max()) / f0


def relax(sim, rad, hops, **attrs):
    st = sim.state
    box = np.asarray(st.box, float)
    pl = PairList(sim.pairs.skin)
    x = st.x.copy()
    pl.build(x, rad, box, 0.0)
    eq = qm.Equilibrium(pl, sim.consts.f0, sim.r_in, ftol=1e-10, max_steps=100000,
                        local_hops=hops)
    for k, v in attrs.items():
        setattr(eq, k, v)
    ok, steps, fmax, energy = eq.relax(x, rad, box, 0.0)
    return ok, x, eq


@pytest.fixture(scope="module")
def foam():
    return jammed_state(seed=3)


@pytest.mark.parametrize("grow, hops", [(0.1, 2), (0.35, 2), (0.5, 2), (0.35, 1)])
def test_local_relaxation_ends_in_the_global_flows_minimum(foam, grow, hops):
    # one bubble grown: Newton continuation gives up (slow chord steps at 10 %, a saddle at
    # 35 % and 50 %: a minimum disappears). The local relaxation (the set may cover the whole
    # 40-bubble foam here) reaches ftol everywhere, in the minimum the flow of the whole foam
    # reaches (same loaded contacts, energy to 1e-8), and never needs that flow
    sim = foam
    f0 = sim.consts.f0
    rad = sim.state.rad.copy()
    rad[np.argsort(rad)[len(rad) // 2]] *= 1.0 + grow
    box = np.asarray(sim.state.box, float)
    ok_g, x_g, eq_g = relax(sim, rad, 0)
    ok_l, x_l, eq_l = relax(sim, rad, hops, LOCAL_FRACTION=1.0)
    assert ok_g and ok_l
    assert eq_g.local_flows == 0 and eq_g.flows == 1
    assert eq_l.local_flows == 1 and eq_l.local_fallbacks == 0
    assert largest_force(x_l, rad, box, f0) < 1e-10
    pairs_g, e_g = loaded_contacts(x_g, rad, box, f0)
    pairs_l, e_l = loaded_contacts(x_l, rad, box, f0)
    assert pairs_l == pairs_g
    assert e_l == pytest.approx(e_g, rel=1e-8, abs=1e-14 * f0 * sim.r_in)
    # and at a fraction of the whole-foam factorisations
    assert eq_l.factorizations < eq_g.factorizations / 2


def test_active_set_grows_when_the_flow_reaches_fixed_bubbles(foam):
    # one ring of neighbours around the saddle is too small for a 35 % growth: the flow
    # pushes bubbles outside the set, which join it (with a set that could not grow the
    # local minimum would not be the foam's)
    sim = foam
    rad = sim.state.rad.copy()
    rad[np.argsort(rad)[len(rad) // 2]] *= 1.35
    ok, x, eq = relax(sim, rad, 1, LOCAL_FRACTION=1.0)
    assert ok and eq.local_grows >= 1 and eq.local_fallbacks == 0
    # a set that may not grow (GROW_FORCE out of reach) ends elsewhere or falls back
    ok2, x2, eq2 = relax(sim, rad, 1, LOCAL_FRACTION=1.0, GROW_FORCE=1e9, LOCAL_ROUNDS=1)
    assert ok2
    moved_apart = float(np.abs(x2 - x).max()) > 1e-6 * sim.r_in
    assert eq2.local_fallbacks == 1 or moved_apart


def test_set_beyond_its_cap_falls_back_to_the_global_flow(foam):
    sim = foam
    rad = sim.state.rad.copy()
    rad[np.argsort(rad)[len(rad) // 2]] *= 1.5
    ok_g, x_g, _ = relax(sim, rad, 0)
    ok, x, eq = relax(sim, rad, 2, LOCAL_CAP=2)
    assert ok and eq.local_flows == 0  # the set was too large from the start
    assert np.array_equal(x, x_g)  # the flow of the whole foam, unchanged


def test_block_curvature_and_the_active_block_of_the_hessian():
    # three bubbles in a row, each pair overlapping: across the line a bubble's own block is
    # the sum of its contacts' tension terms t = -(F0/s)(s - d)/d < 0 (unstable alone: the
    # middle one twice, the ends once); along it the normal stiffness
    box = np.array([10.0, 10.0])
    x = np.array([[3.3, 5.0], [5.0, 5.0], [6.7, 5.0]])
    rad = np.array([1.0, 1.0, 1.0])
    pl = PairList(0.5)
    pl.build(x, rad, box, 0.0)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    t = -0.5 * 0.3 / 1.7
    curv = qm._block_curvature(r, d, s, pl.pi, pl.pj, 3, 1.0)
    assert curv == pytest.approx([t, 2 * t, t], rel=1e-12)
    # the dense block of the active bubbles equals the rows and columns of the full Hessian
    data, ind, ptr = qm._hessian_csc(r, d, s, pl.pi, pl.pj, 3, 1.0, 0.0)
    import scipy.sparse as sp

    full = sp.csc_matrix((data, ind, ptr), shape=(6, 6)).toarray()
    loc = np.array([-1, 0, 1])
    block = qm._local_hessian(r, d, s, pl.pi, pl.pj, loc, 2, 1.0, 0.0)
    assert np.allclose(block, full[2:, 2:], rtol=1e-13, atol=1e-15)


def test_run_with_local_relaxation_holds_equilibrium_and_resumes_bit_identically():
    sc = protocol(n=40, t_star=0.4, tol=1e-5, ftol=1e-9, local_hops=2)
    full = [f for f in stream(sc, chunk_seconds=0.0) if f.kind != "progress"]
    done = full[-1].data
    assert done["ok"] and done["stop_reason"] == "completed", done["message"]
    q = done["integrator"]["quasistatic"]
    assert q["max_force"] <= 1e-9
    assert q["local_flows"] > 0
    blob = checkpoint_after(sc, done["integrator"]["accepted"] - 2)
    sim = Simulation(load_scene(sc), resume=blob)
    assert sim.stage_index == 2
    resumed = [f for f in stream(sc, resume=blob, chunk_seconds=0.0)
               if f.kind not in ("progress", "checkpoint")]
    rows_full = [f.data for f in full if f.kind == "series"]
    rows_res = [f.data for f in resumed if f.kind == "series"]
    assert rows_res and rows_full[rows_res[0]["index"]:] == rows_res
    res = resumed[-1].data["integrator"]
    assert res["accepted"] == done["integrator"]["accepted"]
    for key in ("local_flows", "local_fallbacks", "flows", "relaxations"):
        assert res["quasistatic"][key] == q[key], key
    last_full = [f for f in full if f.kind == "snapshot"][-1].data
    last_res = [f for f in resumed if f.kind == "snapshot"][-1].data
    assert np.array_equal(last_full["positions"], last_res["positions"])


def test_local_hops_field_is_validated():
    sc = protocol(n=24, t_star=0.1, local_hops=-1)
    with pytest.raises(SceneError, match="local_hops"):
        load_scene(sc)
    assert load_scene(protocol(n=24, t_star=0.1)).integrator.quasistatic.local_hops == 0
