"""The quasistatic integrator (docs/engine.md "Quasistatic coarsening"): equilibrium at every
accepted step, gas conservation, exactness where the equilibrium is known, the explicit runs'
convergence towards it as epsilon falls, bit-identical resume, and the scenes it refuses."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from foamlab.engine import quasistatic as qm
from foamlab.engine.effects.elastic import elastic_forces
from foamlab.engine.simulation import Simulation
from foamlab.runner import stream
from foamlab.scene import SceneError, load_scene

from .helpers import checkpoint_after, explicit_scene, reference_contact_area


def protocol(n=40, t_star=1.0, method="quasistatic", epsilon=1e-2, seed=3, phi=0.9, **qs):
    """Place, compress, relax (pc2), then coarsen with ``method``."""
    sc = {"n": n, "phi": phi, "seed": seed, "physics": {"epsilon": epsilon},
          "integrator": {"method": "pc2", "tol": 1e-6, "quasistatic": qs},
          "stages": [
              {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.5, "rate": 2}},
              {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 100}}},
              {"effects": ["elastic", "gas_film"], "until": {"t_star": t_star},
               "integrator": {"method": method}},
          ],
          "output": {"series_dt_star": 0.1, "snapshots": 3}}
    return sc


def max_force(sim):
    st, pl = sim.state, sim.pairs
    pl.ensure(st.x, st.rad, st.box, st.tilt)
    r, d, s = pl.geometry(st.x, st.rad, st.box, st.tilt)
    f = np.zeros_like(st.x)
    elastic_forces(r, d, s, pl.pi, pl.pj, sim.consts.f0, f)
    return float(np.sqrt((f ** 2).sum(1)).max()) / sim.consts.f0


def test_equilibrium_gas_and_n_at_every_accepted_step():
    sc = protocol(n=40, t_star=1.0, ftol=1e-9, tol=1e-5)
    sim = Simulation(load_scene(sc))
    gas0 = float(sim.state.vol.sum())
    seen = {"steps": 0, "worst": 0.0, "drift": 0.0, "n": [], "removals": 0}

    def on_step(info):
        if info.stage != 2:
            return False
        seen["steps"] += 1
        seen["worst"] = max(seen["worst"], max_force(sim))
        seen["drift"] = max(seen["drift"], abs(float(sim.state.vol.sum()) - gas0) / gas0)
        seen["n"].append(info.n)
        seen["removals"] += info.n_before - info.n
        return False

    done = [f for f in sim.frames(on_step=on_step) if f.kind == "done"][0].data
    assert done["ok"] and done["stop_reason"] == "completed", done["message"]
    assert seen["steps"] > 10
    assert seen["worst"] <= 1e-9, seen["worst"]  # ftol, after removals too
    assert seen["drift"] <= 1e-10
    assert all(a >= b for a, b in zip(seen["n"], seen["n"][1:], strict=False))
    assert done["integrator"]["stage_methods"] == ["pc2", "pc2", "quasistatic"]
    qs = done["integrator"]["quasistatic"]
    assert qs["relaxations"] >= 2 * seen["steps"]
    # t keeps t* = epsilon (t - t_gas): the stage spanned 1 t* = 100 in t
    st = done["stages"][2]
    assert st["t_end"] - st["t_start"] == pytest.approx(1.0 / 1e-2, rel=1e-12)


def chain_scene(method="quasistatic", epsilon=1e-2, t_star=0.5, tol=1e-9, small=0.5, big=0.8):
    """Four bubbles on a line through the periodic box, big-small-big-small at equal spacing:
    by symmetry every bubble is at equilibrium (net force 0), so the exact quasistatic
    trajectory is the ODE dV_big/dt = 2 K A(a, R_b, R_s) (1/R_s - 1/R_b) per big bubble."""
    a = 1.0
    box = [4 * a, 4.0]
    pos = [[0.5 * a, 2.0], [1.5 * a, 2.0], [2.5 * a, 2.0], [3.5 * a, 2.0]]
    radii = [big, small, big, small]
    return explicit_scene(
        box, pos, radii,
        [{"effects": ["elastic", "gas_film"], "until": {"t_star": t_star}}],
        physics={"epsilon": epsilon, "r_min": 0.05},
        integrator={"method": method, "tol": 1e-8,
                    "quasistatic": {"tol": tol, "ftol": 1e-12}},
        output={"series_dt_star": 0.05, "snapshots": 2})


def chain_reference(t_star):
    r_in = 0.65
    vb0, vs0 = math.pi * 0.8 ** 2, math.pi * 0.5 ** 2
    total = vb0 + vs0  # per big-small couple

    def rhs(_, y):
        rb = math.sqrt(y[0] / math.pi)
        rs = math.sqrt((total - y[0]) / math.pi)
        area = reference_contact_area(1.0, rb, rs, 2)
        return [2 * r_in ** 2 * area * (1 / rs - 1 / rb)]  # per unit t* (K = eps r_in^2)

    sol = solve_ivp(rhs, (0, t_star), [vb0], rtol=1e-12, atol=1e-14, dense_output=True)
    return lambda ts: math.sqrt(sol.sol(ts)[0] / math.pi)


def test_chain_matches_the_ode_exactly():
    out = [f for f in stream(chain_scene()) if f.kind in ("series", "done")]
    done = out[-1].data
    assert done["ok"], done["message"]
    ref = chain_reference(0.5)
    sim_rows = [f.data["row"] for f in out if f.kind == "series"]
    assert len(sim_rows) > 5
    worst = 0.0
    for row in sim_rows:
        # <R> = (R_b + R_s)/2, R_s from the conserved gas
        rb = ref(row["t_star"])
        rs = math.sqrt((math.pi * (0.8 ** 2 + 0.5 ** 2) - math.pi * rb ** 2) / math.pi)
        worst = max(worst, abs(row["mean_R"] - 0.5 * (rb + rs)))
    assert worst < 1e-6, worst
    assert done["integrator"]["method"] == "quasistatic"


def test_removal_then_equilibrium_again():
    """The small bubbles of a big-small chain vanish (landed on the removal volume); the
    state after the removal is at equilibrium again, the gas is in the big bubbles."""
    sc = chain_scene(small=0.3, big=0.95, t_star=5.0)
    sim = Simulation(load_scene(sc))
    gas0 = float(sim.state.vol.sum())
    after = []

    def on_step(info):
        if info.n < info.n_before:
            after.append((info.n, max_force(sim), float(sim.state.vol.sum())))
        return False

    done = [f for f in sim.frames(on_step=on_step) if f.kind == "done"][0].data
    assert done["ok"], done["message"]
    assert done["n_final"] == 2 and done["removed"] == 2
    assert after and after[0][0] == 2  # both at once (the same crossing time)
    assert after[0][1] <= 1e-12
    assert abs(after[0][2] - gas0) <= 1e-12 * gas0
    assert np.allclose(sim.state.rad, math.sqrt(0.95 ** 2 + 0.3 ** 2), rtol=1e-12)


def test_the_nominal_epsilon_changes_neither_the_cost_nor_the_result():
    """The quasistatic stage steps in t*: the scene's epsilon only converts it to t. The same
    prepared foam coarsened at epsilon = 1e-2 and 1e-4 takes as many gas steps (accepted and
    rejected) and equilibrations to within round-off's share, and ends on the same radii to
    within 10 tol; t at the end scales as 1/epsilon. Round-off differs between the two (the
    rates carry epsilon, and t* is recovered from t), and the adaptive step control turns a
    last-bit difference into another sequence of steps: on one 2-core machine (Intel) the
    counts were equal, on another (AMD) 143 / 23 steps and 310 equilibrations at 1e-2
    against 130 / 24 and 285 at 1e-4 (1e-3: 135 / 25, 296). An epsilon that entered the cost
    would change it by orders of magnitude (t grows 100-fold)."""
    ends = {}
    for eps in (1e-2, 1e-4):
        sim = Simulation(load_scene(protocol(n=40, t_star=0.3, epsilon=eps)))
        done = [f for f in sim.frames() if f.kind == "done"][0].data
        assert done["ok"], done["message"]
        ends[eps] = (sim, done)
    (a, da), (b, db) = ends[1e-2], ends[1e-4]
    sa, sb = da["stages"][-1], db["stages"][-1]
    def near(u, v, rel):
        return abs(u - v) <= rel * max(u, v)

    assert near(sa["steps_accepted"], sb["steps_accepted"], 0.15)
    assert abs(sa["steps_rejected"] - sb["steps_rejected"]) <= max(
        5, 0.3 * sa["steps_rejected"])
    qa, qb = da["integrator"]["quasistatic"], db["integrator"]["quasistatic"]
    assert near(qa["relaxations"], qb["relaxations"], 0.15)
    assert near(qa["factorizations"], qb["factorizations"], 0.3)  # 1124 against 929 (AMD)
    assert np.array_equal(a.state.ids, b.state.ids)
    # measured 1.7e-6 <R_in> (Intel) and 4.2e-6 (AMD)
    assert np.abs(a.state.rad - b.state.rad).max() <= 1e-5 * a.r_in
    assert da["t_star_end"] == pytest.approx(db["t_star_end"], rel=1e-12)
    t_gas_a = a.state.t - da["t_star_end"] / 1e-2
    t_gas_b = b.state.t - db["t_star_end"] / 1e-4
    assert t_gas_a == pytest.approx(t_gas_b, rel=1e-9)  # the same preparation


def test_chain_errors_shrink_with_tol():
    ref = chain_reference(0.5)
    errs = []
    for tol in (1e-4, 1e-7):
        rows = [f.data["row"] for f in stream(chain_scene(tol=tol)) if f.kind == "series"]
        last = rows[-1]
        rb = ref(last["t_star"])
        rs = math.sqrt(0.8 ** 2 + 0.5 ** 2 - rb ** 2)
        errs.append(abs(last["mean_R"] - 0.5 * (rb + rs)))
    assert errs[1] < errs[0] / 10, errs


def uneven_chain(method="quasistatic", eps=1e-2, t_star=0.2):
    """Four different bubbles on a line, placed evenly: not at equilibrium along the line,
    and a saddle held by symmetry across it (the compressed chain would buckle, but no force
    has a transverse component)."""
    sc = chain_scene(method=method, epsilon=eps, t_star=t_star)
    sc["initial"]["radii"] = [0.8, 0.5, 0.7, 0.45]
    return sc


def test_explicit_runs_converge_towards_the_quasistatic_one():
    """An uneven chain (four different bubbles, placed evenly, so not at equilibrium): the
    explicit pc2 run lags the equilibrium by O(epsilon); its distance to the quasistatic run
    at t* = 0.2 (<R> and the positions) falls in proportion to epsilon."""
    def final(sc):
        sim = Simulation(load_scene(sc))
        rows = [f.data["row"] for f in sim.frames() if f.kind == "series"]
        st = sim.state
        order = np.argsort(st.ids)
        return rows[-1], st.x[order] - st.x[order][0]

    ref_row, ref_x = final(uneven_chain("quasistatic", 1e-2))
    dist = []
    for eps in (1e-1, 1e-2, 1e-3):
        row, x = final(uneven_chain("pc2", eps))
        assert row["t_star"] == pytest.approx(ref_row["t_star"], abs=1e-12)
        dist.append((abs(row["mean_R"] - ref_row["mean_R"]) / ref_row["mean_R"],
                     float(np.abs(x - ref_x).max())))
    for a, b in zip(dist, dist[1:], strict=False):
        assert b[0] < a[0] / 5 and b[1] < a[1] / 5, dist


def test_a_saddle_held_by_symmetry_is_continued_by_newton_and_resumes_bit_identically():
    """The uneven chain's equilibria are saddles held by symmetry. The first equilibration
    follows the flow to one; every later one continues along the saddle by Newton (one flow
    in the whole run), the chain stays on its line, and a run resumed from a checkpoint taken
    on the saddle (its indefinite factorisation kept) continues bit-identically."""
    sc = uneven_chain()
    full = [f for f in stream(sc, chunk_seconds=0.0) if f.kind != "progress"]
    done = full[-1].data
    assert done["ok"], done["message"]
    qs = done["integrator"]["quasistatic"]
    assert qs["flows"] == 1 and qs["relaxations"] > 20, qs
    last = [f for f in full if f.kind == "snapshot"][-1].data
    assert np.abs(np.asarray(last["positions"])[:, 1] - 2.0).max() < 1e-12
    accepted = done["integrator"]["accepted"]
    blob = checkpoint_after(sc, accepted // 2)
    resumed = [f for f in stream(sc, resume=blob, chunk_seconds=0.0)
               if f.kind not in ("progress", "checkpoint")]
    rows_full = [f.data for f in full if f.kind == "series"]
    rows_res = [f.data for f in resumed if f.kind == "series"]
    assert rows_res and rows_full[rows_res[0]["index"]:] == rows_res
    # the same work, but for the symbolic analysis of the Hessian's pattern, which a
    # resumed run makes again
    for d in (done, resumed[-1].data):
        d["integrator"]["quasistatic"].pop("analyses")
    assert resumed[-1].data["integrator"] == done["integrator"]


@pytest.mark.parametrize("dy", [0.0, 1e-10])
def test_a_held_saddle_is_left_once_its_symmetry_breaks(dy):
    """On the uneven chain's saddle (its factorisation kept), a bubble moved along the line
    is brought back by Newton and the chain stays on its line; moved across it by as little
    as 1e-10 as well, the symmetry is broken and the equilibration leaves the saddle for a
    minimum (the chain buckles), as the overdamped flow does, where Newton alone would
    restore the line and stop on the saddle."""
    sim = Simulation(load_scene(uneven_chain()))
    steps = []

    def three_gas_steps(info):  # stops the run after them
        if isinstance(sim.integrator, qm.Quasistatic):
            steps.append(info)
        return len(steps) >= 3

    for _ in sim.frames(on_step=three_gas_steps):
        pass
    eq = sim.integrator.eq
    assert isinstance(eq._kept, qm._LUSolve) and hessian_min_eigenvalue(sim) < -0.1
    st = sim.state
    st.x[1, 0] += 1e-2
    st.x[1, 1] += dy
    ok, flow_steps, fmax, _ = eq.relax(st.x, st.rad, st.box, st.tilt)
    assert ok and fmax < 1e-12
    across = float(np.abs(st.x[:, 1] - st.x[0, 1]).max())
    if dy == 0.0:
        assert flow_steps == 0 and across == 0.0
        assert hessian_min_eigenvalue(sim) < -0.1
    else:
        assert flow_steps > 0 and across > 0.1
        assert hessian_min_eigenvalue(sim) > -1e-5


def test_resume_is_bit_identical():
    sc = protocol(n=24, t_star=0.6, tol=1e-5)
    full = [f for f in stream(sc, chunk_seconds=0.0) if f.kind != "progress"]
    blob = checkpoint_after(sc, full[-1].data["integrator"]["accepted"] - 2)
    sim = Simulation(load_scene(sc), resume=blob)
    assert sim.stage_index == 2  # resumed inside the quasistatic stage
    resumed = [f for f in stream(sc, resume=blob, chunk_seconds=0.0)
               if f.kind not in ("progress", "checkpoint")]
    rows_full = [f.data for f in full if f.kind == "series"]
    rows_res = [f.data for f in resumed if f.kind == "series"]
    assert rows_res
    assert rows_full[rows_res[0]["index"]:] == rows_res
    done_full = full[-1].data
    done_res = resumed[-1].data
    for key in ("t_end", "n_final", "removed"):
        assert done_full[key] == done_res[key]
    assert done_full["integrator"]["accepted"] == done_res["integrator"]["accepted"]
    last_full = [f for f in full if f.kind == "snapshot"][-1].data
    last_res = [f for f in resumed if f.kind == "snapshot"][-1].data
    assert np.array_equal(last_full["positions"], last_res["positions"])
    assert np.array_equal(last_full["radii"], last_res["radii"])


def test_scene_wide_quasistatic_runs_mechanical_stages_with_pc2():
    sc = protocol(n=30, t_star=0.3)
    sc["integrator"]["method"] = "quasistatic"
    del sc["stages"][2]["integrator"]
    done = [f for f in stream(sc) if f.kind == "done"][0].data
    assert done["ok"], done["message"]
    assert done["integrator"]["method"] == "quasistatic"
    assert done["integrator"]["stage_methods"] == ["pc2", "pc2", "quasistatic"]


def test_gas_only_stage_is_accepted_and_keeps_positions():
    sc = chain_scene()
    sc["stages"][0]["effects"] = ["gas_film"]
    sim = Simulation(load_scene(sc))
    x0 = sim.state.x.copy()
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    assert done["ok"]
    assert np.array_equal(sim.state.x, x0)


@pytest.mark.parametrize("mutate, field", [
    (lambda sc: sc["stages"][0].update(integrator={"method": "quasistatic"}),
     "stages[0].integrator.method"),
    (lambda sc: sc["stages"][1].update(integrator={"method": "quasistatic"}),
     "stages[1].integrator.method"),
    (lambda sc: (sc["stages"][2]["effects"].append("shear"),
                 sc["stages"][2].update(integrator=None, shear={"rate": 1e-4}),
                 sc["integrator"].update(method="quasistatic")),
     "integrator.method"),
    (lambda sc: sc["stages"][2].update(integrator={"method": "euler"}),
     "stages[2].integrator.method"),
    (lambda sc: sc["integrator"]["quasistatic"].update(ftol=0.0),
     "integrator.quasistatic.ftol"),
    (lambda sc: sc["integrator"]["quasistatic"].update(dt_star_min=1.0, dt_star_max=0.5),
     "integrator.quasistatic"),
    (lambda sc: sc["stages"][2].update(integrator={"method": "rk4"}),
     "stages[2].integrator.method"),
])
def test_refused_combinations_name_the_field(mutate, field):
    sc = protocol()
    mutate(sc)
    with pytest.raises(SceneError) as exc:
        load_scene(sc)
    locs = [loc for loc, _ in exc.value.errors]
    assert any(loc == field or loc.startswith(field) for loc in locs), exc.value.errors


def test_schema_publishes_the_method_and_its_parameters():
    from foamlab.scene.schema import scene_schema

    sch = scene_schema()
    defs = sch["$defs"]
    assert "quasistatic" in defs["Integrator"]["properties"]["method"]["enum"]
    props = defs["QuasistaticParams"]["properties"]
    for key in ("ftol", "tol", "dt_star_initial", "dt_star_min", "dt_star_max", "jump",
                "dt_star_event", "newton_steps", "max_relax_steps", "avalanche_steps", "flow_step"):
        assert props[key]["description"]
        assert "default" in props[key]
    assert "integrator" in defs["Stage"]["properties"]


def hessian_min_eigenvalue(sim):
    """The lowest eigenvalue of the elastic Hessian at the current state, assembled densely
    here from the pair law (docs/model.md §1: ``U = F0 (s - d)^2 / (2 s)`` per touching pair;
    independent of the integrator's own sparse Hessian), in sigma0 = F0 / <R>.

    (Central differences of the forces are no check here: the limit leaves bubbles that lost
    a contact at exactly touching distance, where a difference step opens a spurious one.)"""
    st, pl = sim.state, sim.pairs
    n, dim = st.x.shape
    pl.ensure(st.x, st.rad, st.box, st.tilt)
    r, d, s = pl.geometry(st.x, st.rad, st.box, st.tilt)
    f0 = sim.consts.f0
    h = np.zeros((n * dim, n * dim))
    for q in np.where(d < s)[0]:
        i, j = int(pl.pi[q]), int(pl.pj[q])
        nq = r[q] / d[q]
        k = f0 / s[q]
        block = k * np.outer(nq, nq) - k * (s[q] - d[q]) / d[q] * (np.eye(dim) - np.outer(nq, nq))
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            h[a * dim:(a + 1) * dim, b * dim:(b + 1) * dim] += sign * block
    sigma0 = f0 / float(st.rad.mean())
    return float(np.linalg.eigvalsh(h)[0]) / sigma0


def test_every_accepted_state_is_a_minimum_not_a_saddle():
    """The limit holds the foam in a minimum of the elastic energy: a state where the force
    vanishes but the energy curves down (a bubble left between two contacts as a third one
    opens) is left along the gradient flow, as overdamped dynamics leaves it. Newton alone
    converges to such saddles."""
    sc = protocol(n=30, t_star=0.6, ftol=1e-9, tol=1e-5, seed=5)
    sim = Simulation(load_scene(sc))
    worst = [0.0, 0]

    def on_step(info):
        if info.stage == 2:
            worst[0] = min(worst[0], hessian_min_eigenvalue(sim))
            worst[1] += 1
        return False

    done = [f for f in sim.frames(on_step=on_step) if f.kind == "done"][0].data
    assert done["ok"], done["message"]
    assert worst[1] > 5
    assert worst[0] > -1e-5, worst  # marginal curvatures (above -1e-6 sigma0) allowed
