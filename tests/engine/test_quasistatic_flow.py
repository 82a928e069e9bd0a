"""The gradient flows of the quasistatic equilibration (docs/engine.md "Quasistatic
coarsening"): the explicit overdamped flow (``integrator.quasistatic.flow = "explicit"``)
and the linearly implicit one end in the same minimum as the overdamped dynamics itself."""

import numpy as np
import pytest

from foamlab.engine import quasistatic as qm
from foamlab.engine.effects.elastic import elastic_forces
from foamlab.engine.neighbors import PairList
from foamlab.engine.simulation import Simulation
from foamlab.scene import SceneError, load_scene

from .test_quasistatic import protocol


def test_euler_chunk_is_the_overdamped_flow_of_two_bubbles():
    # two bubbles of radius 1 at distance 1.8: d(s - d)/dtau = -2 (F0/s) (s - d) exactly, so
    # explicit Euler multiplies the overlap by (1 - 2 k h) per step, h = c / (2 L) with
    # L = k + |t| (here 1 - 2 k h = xi / (1 - xi + xi): the overlap squares each step)
    box = np.array([10.0, 10.0])
    x = np.array([[4.1, 5.0], [5.9, 5.0]])
    rad = np.array([1.0, 1.0])
    pl = PairList(0.5)
    pl.build(x, rad, box, 0.0)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    f = np.zeros_like(x)
    touch = d < s
    f0, c = 1.0, 1.0
    gaps = []
    y = x.copy()
    for _ in range(3):
        dd = float(np.linalg.norm(y[1] - y[0]))
        gaps.append(2.0 - dd)
        k = f0 / 2.0
        lam = k + k * (2.0 - dd) / dd
        expect = (2.0 - dd) * (1.0 - 2.0 * k * c / (2.0 * lam))
        taken, flips, tau = qm._euler_chunk(y, rad, pl.pi, pl.pj, pl.m, box, 0.0, f0, c, 1,
                                            10.0, r, d, s, f, touch)
        assert taken == 1 and flips == 0 and tau > 0
        assert 2.0 - float(np.linalg.norm(y[1] - y[0])) == pytest.approx(expect, rel=1e-12)
    assert gaps[-1] < gaps[0]
    assert 0.0 < 2.0 - float(np.linalg.norm(y[1] - y[0])) < 1e-7
    # it stops before a step that would take a bubble further than the slack
    taken, *_ = qm._euler_chunk(y, rad, pl.pi, pl.pj, pl.m, box, 0.0, f0, c, 10, 1e-12,
                                r, d, s, f, touch)
    assert taken == 0


def jammed_state(seed=3):
    sc = protocol(n=40, seed=seed)
    sc["stages"] = sc["stages"][:2]
    sim = Simulation(load_scene(sc))
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    assert done["ok"]
    return sim


def loaded_contacts(x, rad, box, f0):
    pl = PairList(0.2 * float(rad.mean()))
    pl.build(x, rad, box, 0.0)
    r, d, s = pl.geometry(x, rad, box, 0.0)
    f = np.zeros_like(x)
    energy = elastic_forces(r, d, s, pl.pi, pl.pj, f0, f)
    loaded = (1.0 - d / s) > 1e-5
    pairs = {(min(a, b), max(a, b)) for a, b in zip(pl.pi[loaded].tolist(),
                                                  pl.pj[loaded].tolist(), strict=True)}
    return pairs, energy


@pytest.mark.parametrize("grow", [0.35, 0.5])
def test_both_flows_end_in_the_minimum_the_overdamped_dynamics_reaches(grow):
    sim = jammed_state()
    st, f0 = sim.state, sim.consts.f0
    r_in = sim.r_in
    rad = st.rad.copy()
    rad[np.argsort(rad)[len(rad) // 2]] *= 1.0 + grow  # a minimum disappears: a rearrangement
    box = np.asarray(st.box, float)
    ends = {}
    for flow in ("implicit", "explicit", "reference"):
        pl = PairList(sim.pairs.skin)
        x = st.x.copy()
        pl.build(x, rad, box, 0.0)
        eq = qm.Equilibrium(pl, f0, r_in, ftol=1e-10, max_steps=100000,
                            flow="implicit" if flow == "implicit" else "explicit")
        if flow == "reference":  # explicit Euler at a fifth of the step, polished late
            eq.euler_factor, eq.polish_force = 0.2, 1e-7
        ok, steps, fmax, energy = eq.relax(x, rad, box, 0.0)
        assert ok and fmax < 1e-10
        assert eq.flows >= 1  # Newton continuation gave up: the flow decided
        ends[flow] = (x, *loaded_contacts(x, rad, box, f0))
    ref = ends["reference"]
    for flow in ("implicit", "explicit"):
        x, pairs, energy = ends[flow]
        assert pairs == ref[1], flow
        assert energy == pytest.approx(ref[2], rel=1e-8, abs=1e-14 * f0 * r_in)


def test_explicit_run_is_within_what_the_gas_tolerance_allows():
    # 1 t* of a 40-bubble foam: the explicit-flow run is no further from the implicit run at
    # the same tol than a tenfold change of tol moves the implicit run (both pick branches
    # at the same rearrangements)
    out = {}
    for flow, tol in (("implicit", 1e-6), ("explicit", 1e-6), ("implicit", 1e-7)):
        sim = Simulation(load_scene(protocol(n=40, t_star=1.0, ftol=1e-9, tol=tol,
                                             flow=flow)))
        done = [f for f in sim.frames() if f.kind == "done"][0].data
        assert done["ok"] and done["stop_reason"] == "completed", done["message"]
        q = done["integrator"]["quasistatic"]
        assert q["max_force"] <= 1e-9
        out[flow, tol] = (sim.state.ids.copy(), sim.state.rad.copy(), q)
    ids, rad, q = out["implicit", 1e-6]
    assert q["explicit_steps"] == 0 and out["explicit", 1e-6][2]["explicit_steps"] > 0
    for key in (("explicit", 1e-6), ("implicit", 1e-7)):
        assert np.array_equal(out[key][0], ids), key
    spread = float(np.abs(out["implicit", 1e-7][1] - rad).max())
    diff = float(np.abs(out["explicit", 1e-6][1] - rad).max())
    assert diff <= 2.0 * max(spread, 1e-5 * float(rad.mean())), (diff, spread)


def test_unknown_flow_is_refused_naming_the_field():
    sc = protocol(flow="rk4")
    with pytest.raises(SceneError) as exc:
        load_scene(sc)
    locs = [loc for loc, _ in exc.value.errors]
    assert any("integrator.quasistatic.flow" in loc for loc in locs), exc.value.errors
    assert load_scene(protocol()).integrator.quasistatic.flow == "implicit"


def test_a_step_rejected_across_a_rearrangement_shrinks_in_proportion_and_caps_the_next():
    # a step whose equilibration followed the flow (the rates jump inside it) has an error
    # estimate first order in h: the retry is shrunk by 0.9 tol/err (not its cube root, which
    # took 3-5 retries, each following the flow again), and the steps up to the rejected
    # step's end are capped at that size (growing from a step that stopped short of the
    # rearrangement would cross it too long again)
    log = []
    attempt, land = qm.Quasistatic._attempt, qm.Quasistatic._land

    def logged(self, dyn, state, h):
        err, why = attempt(self, dyn, state, h)
        ok = (err <= self.tol or self._event_taken) and not why
        log.append((state.t, h, err, why, ok, self._flow_used > 0, self._landing, state.n))
        return err, why

    def landing(self, *a):
        self._landing = True
        try:
            return land(self, *a)
        finally:
            self._landing = False

    qm.Quasistatic._landing = False
    sim = Simulation(load_scene(protocol(n=40, t_star=1.0, ftol=1e-9, tol=1e-6)))
    try:
        qm.Quasistatic._attempt, qm.Quasistatic._land = logged, landing
        done = [f for f in sim.frames() if f.kind == "done"][0].data
    finally:
        qm.Quasistatic._attempt, qm.Quasistatic._land = attempt, land
        del qm.Quasistatic._landing
    assert done["ok"], done["message"]
    tol = 1e-6
    seen = 0
    steps = [e for e in log if not e[6]]  # the landing retakes are not step control's
    for k, (t, h, err, why, ok, flowed, _, n) in enumerate(steps[:-1]):
        if ok or why or not flowed:
            continue
        seen += 1
        cap = h * max(0.2, 0.9 * tol / err)
        nxt = steps[k + 1]
        assert nxt[0] == t and nxt[1] <= cap * (1 + 1e-12), (h, err, nxt[1], cap)
        for later in steps[k + 1:]:
            if later[0] >= t + h or later[7] != n:  # passed, or a removal restarted
                break
            assert later[1] <= cap * (1 + 1e-12), (t, h, later)
    assert seen >= 3


def test_resume_with_a_step_cap_pending_is_bit_identical():
    import time

    from foamlab.runner import stream

    sc = protocol(n=40, t_star=0.15, ftol=1e-9, tol=1e-6)
    full = [f for f in stream(sc, chunk_seconds=0.0) if f.kind != "progress"]
    # a checkpoint taken after the first accepted gas step that leaves a cap pending (the
    # run's own checkpoint frames carry the same bytes: Simulation.checkpoint)
    sim = Simulation(load_scene(sc))
    pending = None
    for f in sim.frames(chunk_seconds=0.0):
        if (f.kind == "progress" and sim.stage_index == 2
                and sim.integrator.members["quasistatic"].event_caps):
            pending = sim.checkpoint(time.perf_counter())
            break
    assert pending is not None  # a checkpoint taken while a cap was pending
    back = Simulation(load_scene(sc), resume=pending)
    assert back.stage_index == 2 and back.integrator.members["quasistatic"].event_caps
    resumed = [f for f in stream(sc, resume=pending, chunk_seconds=0.0)
               if f.kind not in ("progress", "checkpoint")]
    last_full = [f for f in full if f.kind == "snapshot"][-1].data
    last_res = [f for f in resumed if f.kind == "snapshot"][-1].data
    assert np.array_equal(last_full["positions"], last_res["positions"])
    assert np.array_equal(last_full["radii"], last_res["radii"])
    assert full[-1].data["integrator"]["accepted"] == resumed[-1].data["integrator"]["accepted"]


def test_explicit_flow_follows_the_list_through_rebuilds_that_keep_the_pair_count(
        monkeypatch):
    # the list is rebuilt before every explicit chunk, every other build listing its pairs
    # in reverse order (a list as valid as any other): so a rebuild renumbers the pairs
    # while it keeps their count, and each chunk must still start from which pairs of the
    # current list touch
    from foamlab.engine import neighbors as nb

    build = nb.PairList.build

    def alternating_build(self, *a, **k):
        build(self, *a, **k)
        if self.n_builds % 2:
            self.pi, self.pj = self.pi[::-1].copy(), self.pj[::-1].copy()
            self.m = np.ascontiguousarray(self.m[::-1])

    slack = qm.Equilibrium._slack

    def rebuilt_slack(self, x, rad, box, tilt):
        self.pairs.build(x, rad, box, tilt)
        return slack(self, x, rad, box, tilt)

    chunk = qm._euler_chunk
    seen = []

    def checked(x, rad, pi, pj, m, box, tilt, f0, c, nmax, slack, r, d, s, f, touch):
        rr = nb.pair_vectors(x, pi, pj, m, box, tilt)
        dd = np.sqrt((rr ** 2).sum(axis=1))
        assert np.array_equal(touch, dd < rad[pi] + rad[pj])
        seen.append((len(pi), int(pi[0]), int(pj[0])))
        return chunk(x, rad, pi, pj, m, box, tilt, f0, c, nmax, slack, r, d, s, f, touch)

    monkeypatch.setattr(nb.PairList, "build", alternating_build)
    monkeypatch.setattr(qm.Equilibrium, "_slack", rebuilt_slack)
    monkeypatch.setattr(qm, "_euler_chunk", checked)
    sim = Simulation(load_scene(protocol(n=40, t_star=0.3, ftol=1e-9, tol=1e-6,
                                         flow="explicit")))
    done = [f for f in sim.frames() if f.kind == "done"][0].data
    assert done["ok"], done["message"]
    assert done["integrator"]["quasistatic"]["explicit_steps"] > 0
    # chunks ran on lists of one count in both orders
    assert any(a[0] == b[0] and a[1:] != b[1:] for a, b in zip(seen, seen[1:], strict=False))
