"""The shear effect: Lees–Edwards boundaries, affine background flow, and G*(omega) in time.

Physics checked (docs/model.md §1, §4):
- with nothing else listed, bubbles follow the affine flow exactly, x(t) = x0 + gamma(t) y0;
- contacts across the sheared y boundary are the minimum images under the tilt (brute force),
  before and after the tilt wraps by Lx/Ly, and the forces are continuous across the wrap;
- quasi-static steady shear of a jammed packing: d(shear_stress)/d(gamma) = G0 of the Hessian,
  and dE/dgamma = V * shear_stress (the virial sign and normalisation of docs/model.md §4);
- small-amplitude oscillatory shear: the fitted G', G'' equal the linear-response mean-field
  G*(omega) (drag relative to the affine flow is exactly that model).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import foamlab
from foamlab.engine.dynamics import StageDynamics
from foamlab.engine.effects import Constants, build_effects
from foamlab.engine.effects.shear import Shear, ShearParams, wrap_tilt
from foamlab.engine.geometry import brute_force_contacts, minimum_image_array, volume_of
from foamlab.engine.neighbors import PairList
from foamlab.engine.rheology import fit_oscillatory_moduli, gstar_spectrum
from foamlab.engine.simulation import Simulation
from foamlab.engine.state import State
from foamlab.runner import stream
from foamlab.scene import SceneError, load_scene

NO_SERIES = {"series_dt_star": None, "series_dt": None, "snapshots": 1}


def initial(box, x, r) -> dict:
    return {"box": list(map(float, box)), "positions": np.asarray(x).tolist(),
            "radii": list(map(float, r))}


def brute_force_energy_stress(x, rad, box, tilt, f0):
    """(E, sigma_xy) from every minimum-image pair: U = (f0/2) s (1-d/s)^2,
    sigma_xy = -(1/V) sum f r_x r_y / d (docs/model.md §1, §2)."""
    pairs, r = brute_force_contacts(x, rad, box, tilt)
    if len(pairs) == 0:
        return 0.0, 0.0
    d = np.sqrt((r**2).sum(axis=1))
    s = rad[pairs[:, 0]] + rad[pairs[:, 1]]
    xi = 1.0 - d / s
    energy = float(np.sum(0.5 * f0 * s * xi**2))
    stress = float(-np.sum(f0 * xi * r[:, 0] * r[:, 1] / d) / np.prod(box))
    return energy, stress


def brute_force_forces(x, rad, box, tilt, f0):
    """Force on each bubble [n, dim]: -f n on i, +f n on j, n = r_ij/d."""
    pairs, r = brute_force_contacts(x, rad, box, tilt)
    out = np.zeros_like(x)
    if len(pairs):
        d = np.sqrt((r**2).sum(axis=1))
        s = rad[pairs[:, 0]] + rad[pairs[:, 1]]
        fvec = (f0 * (1.0 - d / s) / d)[:, None] * r
        np.add.at(out, pairs[:, 0], -fvec)
        np.add.at(out, pairs[:, 1], fvec)
    return out


@pytest.fixture(scope="module")
def jammed64():
    """A relaxed jammed 2D packing (N = 64, phi = 0.9) made by the engine's own protocol:
    place at phi = 0.45, compress, relax elastically (max residual force ~1e-7 F0)."""
    scene = {
        "seed": 2, "dim": 2, "n": 64, "phi": 0.9, "radius": {"mean": 0.006, "cv": 0.21},
        "integrator": {"method": "pc2", "tol": 1e-6},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic"], "until": {"t": 3000.0}},
        ],
        "output": NO_SERIES,
    }
    snap = foamlab.run(scene).snapshots[-1]
    x, rad, box = snap["positions"], snap["radii"], snap["box"]
    f0 = float(rad.mean())
    resid = np.abs(brute_force_forces(x, rad, box, 0.0, f0)).max() / f0
    assert resid < 1e-5, f"preparation did not relax: max force {resid:.2e} F0"
    return x, rad, box, f0


# --------------------------------------------------------------------------------------------
# Kinematics: affine flow and Lees–Edwards images
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("block, strain", [
    ({"rate": 1e-2}, lambda t: 1e-2 * t),  # to gamma = 0.7: the tilt wraps once (Lx = Ly)
    ({"gamma0": 0.3, "omega": 0.05}, lambda t: 0.3 * math.sin(0.05 * t)),
    ({"rate": -4e-3}, lambda t: -4e-3 * t),
])
def test_shear_alone_moves_bubbles_with_the_affine_flow(block, strain):
    rng = np.random.default_rng(5)
    box = np.array([1.0, 1.0])
    x0 = rng.uniform(0.0, 1.0, (7, 2))
    rad = rng.uniform(0.05, 0.08, 7)
    t_end = 70.0
    res = foamlab.run({
        "initial": initial(box, x0, rad), "integrator": {"method": "pc2", "tol": 1e-10},
        "stages": [{"effects": ["shear"], "shear": block, "until": {"t": t_end}}],
        "output": NO_SERIES,
    })
    snap = res.snapshots[-1]
    gamma = strain(t_end)
    assert snap["tilt"] == pytest.approx(wrap_tilt(gamma, box), abs=1e-12)
    assert abs(snap["tilt"]) <= 0.5
    expected = x0.copy()
    expected[:, 0] += gamma * x0[:, 1]
    # equal modulo the (sheared) lattice: the snapshot is wrapped into the primary cell
    diff = minimum_image_array(snap["positions"] - expected, box, snap["tilt"])
    assert np.abs(diff).max() < 1e-9
    np.testing.assert_array_equal(snap["radii"], rad)


def _dynamics(x, rad, box, rate, effects=("elastic", "shear")):
    f0 = float(rad.mean())
    consts = Constants(dim=2, r_in=f0, f0=f0, mu0=1.0, epsilon=0.0, k_film=0.0, r_min=0.1,
                       gas_bulk_ratio=0.0)
    pairs = PairList(0.5 * f0)
    effs = build_effects(list(effects), consts, {"shear": ShearParams(rate=rate)})
    dyn = StageDynamics(effs, pairs, consts.mu0)
    dyn.start(0.0, State(x=x.copy(), vol=volume_of(rad, 2), rad=rad, box=box))  # t0=0, tilt 0
    return dyn, f0


@pytest.mark.parametrize("tilt", [-0.45, -0.3, -0.1, 0.0, 0.05, 0.2, 0.35, 0.49, 0.6, 0.8, 1.1])
def test_pair_across_the_y_boundary_interacts_by_the_lees_edwards_minimum_image(tilt):
    """Bubble 0 near y = 0, bubble 1 near y = Ly: they touch only through the image shifted by
    tilt*Ly, i.e. for r_x = 0.2 - tilt (mod 1) within 0.19 of zero."""
    box = np.array([1.0, 1.0])
    x = np.array([[0.5, 0.02], [0.7, 0.97], [0.1, 0.5]])
    rad = np.array([0.1, 0.1, 0.1])
    rate = 1e-3
    dyn, f0 = _dynamics(x, rad, box, rate)
    t = tilt / rate
    dx = np.zeros_like(x)
    ev = dyn.evaluate(t, x.copy(), rad, box, 0.0, dx, np.zeros(3))
    assert ev.tilt == pytest.approx(wrap_tilt(tilt, box), abs=1e-12)
    e_ref, _ = brute_force_energy_stress(x, rad, box, ev.tilt, f0)
    # the same lattice for the unwrapped strain: wrapping changes nothing physical
    assert brute_force_energy_stress(x, rad, box, tilt, f0)[0] == pytest.approx(e_ref, abs=1e-15)
    assert ev.energy == pytest.approx(e_ref, rel=1e-12, abs=1e-18)
    forces = dx.copy()
    forces[:, 0] -= rate * x[:, 1]  # minus the background flow, mu0 = 1
    np.testing.assert_allclose(forces, brute_force_forces(x, rad, box, ev.tilt, f0),
                               rtol=1e-12, atol=1e-15)
    rx = (0.2 - tilt + 0.5) % 1.0 - 0.5
    touching = math.hypot(rx, 0.05) < 0.2
    assert (ev.energy > 0.0) == touching


def test_forces_are_continuous_across_the_tilt_wrap(jammed64):
    x, rad, box, f0 = jammed64
    rate = 1e-3
    dyn, _ = _dynamics(x, rad, box, rate)
    t_wrap = 0.5 * box[0] / box[1] / rate  # tilt reaches Lx/(2 Ly): it jumps to -Lx/(2 Ly)
    out = []
    for t in (t_wrap - 1e-6, t_wrap + 1e-6):
        dx = np.zeros_like(x)
        ev = dyn.evaluate(t, x.copy(), rad, box, 0.0, dx, np.zeros(len(rad)))
        dx[:, 0] -= rate * x[:, 1]
        out.append((ev.tilt, ev.energy, dx, dyn.pairs.n_builds))
    (tilt_a, e_a, f_a, builds_a), (tilt_b, e_b, f_b, builds_b) = out
    assert tilt_a == pytest.approx(0.5, abs=1e-8) and tilt_b == pytest.approx(-0.5, abs=1e-8)
    assert builds_b == builds_a + 1  # the jump is a large deformation: the list is rebuilt
    assert e_a > 0 and e_b == pytest.approx(e_a, rel=1e-6)
    assert np.abs(f_b - f_a).max() < 1e-6 * np.abs(f_a).max()


def test_sheared_run_across_the_wrap_matches_brute_force_at_every_row():
    """A dense 30-bubble foam sheared to gamma = 0.7 (the tilt wraps): every series row's energy
    and shear stress equal the O(N^2) minimum-image values of the state it was taken from."""
    scene = {
        "seed": 4, "n": 30, "phi": 0.88, "radius": {"mean": 0.006, "cv": 0.2},
        "integrator": {"method": "pc2", "tol": 1e-6},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic", "shear"], "shear": {"rate": 2e-3}, "until": {"t": 350.0}},
        ],
        "output": {"series_dt_star": None, "series_dt": 5.0, "snapshots": 0},
    }
    sim = Simulation(load_scene(scene))
    checked, tilts = 0, []
    for fr in sim.frames():
        if fr.kind != "series" or sim.stage_index != 1:
            continue
        st, row = sim.state, fr.data["row"]
        e_ref, s_ref = brute_force_energy_stress(st.x, st.rad, st.box, st.tilt, sim.consts.f0)
        assert row["energy"] == pytest.approx(e_ref, rel=1e-10)
        assert row["shear_stress"] == pytest.approx(s_ref, rel=1e-9, abs=1e-14)
        assert abs(st.tilt) <= 0.5 * st.box[0] / st.box[1] + 1e-12
        tilts.append(st.tilt)
        checked += 1
    assert checked > 60
    assert min(tilts) < -0.15 and max(tilts) > 0.45  # the run crossed the wrap
    assert sim.stage_reports[1]["pair_builds"] > 1


def test_shear_resumes_from_a_checkpoint_bit_identically():
    scene = {
        "seed": 4, "n": 20, "phi": 0.88,
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic", "shear"], "shear": {"gamma0": 0.02, "omega": 0.1},
             "until": {"t": 120.0}},
        ],
        "output": {"series_dt_star": None, "series_dt": 10.0, "snapshots": 1},
    }
    full, blobs = [], []
    for fr in stream(scene, checkpoint_every=0.0, chunk_seconds=0.0):
        if fr.kind == "checkpoint":
            blobs.append(fr.data["blob"])
        elif fr.kind == "snapshot":
            full.append(fr.data)
    sim = Simulation(load_scene(scene), resume=blobs[int(0.8 * len(blobs))])
    assert sim.stage_index == 1
    resumed = [fr.data for fr in sim.frames() if fr.kind == "snapshot"]
    np.testing.assert_array_equal(resumed[-1]["positions"], full[-1]["positions"])
    assert resumed[-1]["tilt"] == full[-1]["tilt"] != 0.0


def test_a_stage_without_shear_never_calls_it_and_keeps_tilt_zero(monkeypatch, jammed64):
    x, rad, box, _ = jammed64

    def boom(*args, **kwargs):
        raise AssertionError("the shear effect ran in a stage that does not list it")

    for name in ("__init__", "start", "box_at", "add_flow", "strain", "strain_rate"):
        monkeypatch.setattr(Shear, name, boom)
    res = foamlab.run({
        "initial": initial(box, x, rad),
        "stages": [{"effects": ["elastic"], "until": {"t": 50.0}},
                   {"effects": ["elastic", "gas_film"], "until": {"t_star": 0.01}}],
        "output": {"series_dt_star": 0.005, "series_dt": 10.0, "snapshots": 3},
    })
    assert res.summary["ok"]
    assert all(s["tilt"] == 0.0 for s in res.snapshots)


# --------------------------------------------------------------------------------------------
# Mechanics: G0 from quasi-static shear, G*(omega) from oscillatory shear
# --------------------------------------------------------------------------------------------


def test_quasistatic_steady_shear_stress_slope_is_g0(jammed64):
    x, rad, box, f0 = jammed64
    rate, gamma_end = 5e-7, 1e-3
    res = foamlab.run({
        "initial": initial(box, x, rad), "integrator": {"method": "pc2", "tol": 1e-8},
        "stages": [{"effects": ["elastic", "shear"], "shear": {"rate": rate},
                    "until": {"t": gamma_end / rate}}],
        "output": {"series_dt_star": None, "series_dt": 20.0, "snapshots": 0},
    })
    gamma = rate * res.series["t"]
    stress, energy = res.series["shear_stress"], res.series["energy"]
    late = gamma >= 0.5 * gamma_end  # after the transient (slowest relaxation time ~ 1e2)
    slope = np.polyfit(gamma[late], stress[late], 1)[0]
    g0 = gstar_spectrum(x, rad, box, f0=f0, omega=[1.0], damping="mean_field").g0
    assert g0 > 0
    assert slope == pytest.approx(g0, rel=0.05)  # measured: +2.3 %
    assert stress[-1] - stress[0] > 0.5 * g0 * gamma_end  # positive strain, rising stress
    # dE/dgamma = V sigma (docs/model.md §4): the energy gained is the work V int sigma dgamma
    # less what
    # the non-affine drag dissipates, which vanishes in the quasi-static limit
    volume = float(np.prod(box))
    work = volume * float(np.sum(0.5 * (stress[1:] + stress[:-1]) * np.diff(gamma)))
    gained = energy[-1] - energy[0]
    assert 0.0 < gained <= work
    assert gained == pytest.approx(work, rel=5e-3)
    # E(gamma)/V ~ sigma gamma + G0 gamma^2 / 2 with sigma the series' shear stress at gamma = 0
    quad, lin, _ = np.polyfit(gamma, (energy - energy[0]) / volume, 2)
    assert lin == pytest.approx(stress[0], rel=1e-3)
    assert 2.0 * quad == pytest.approx(g0, rel=0.05)


def test_oscillatory_shear_reproduces_mean_field_gstar(jammed64):
    """Small amplitude (gamma0 = 1e-4), elastic + shear: after the transients (slowest mode
    ~ 1e2 time units) the stress is gamma0 (G' sin + G'' cos) with the linear-response values."""
    x, rad, box, f0 = jammed64
    omegas = np.array([0.01, 0.05, 0.2])
    spec = gstar_spectrum(x, rad, box, f0=f0, omega=omegas, damping="mean_field")
    gamma0 = 1e-4
    for k, omega in enumerate(omegas):
        period = 2.0 * math.pi / omega
        t_fit = max(1200.0, 2.0 * period)
        t_end = t_fit + 2.0 * period
        res = foamlab.run({
            "initial": initial(box, x, rad), "integrator": {"method": "pc2", "tol": 1e-6},
            "stages": [{"effects": ["elastic", "shear"],
                        "shear": {"gamma0": gamma0, "omega": float(omega)},
                        "until": {"t": t_end}}],
            "output": {"series_dt_star": None, "series_dt": period / 40, "snapshots": 0},
        })
        g1, g2 = fit_oscillatory_moduli(res.series["t"], res.series["shear_stress"],
                                        gamma0=gamma0, omega=float(omega), t_from=t_fit)
        assert g1 == pytest.approx(spec.g_prime[k], rel=1e-2), f"G' at omega={omega}"
        assert g2 == pytest.approx(spec.g_double_prime[k], rel=1e-2), f"G'' at omega={omega}"


def test_fit_recovers_known_moduli_from_uneven_samples():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0.0, 300.0, 400))
    stress = 3e-3 + 1e-4 * (0.7 * np.sin(0.1 * (t - 5.0)) + 0.2 * np.cos(0.1 * (t - 5.0)))
    g1, g2 = fit_oscillatory_moduli(t, stress, gamma0=1e-4, omega=0.1, t0=5.0, t_from=50.0)
    assert (g1, g2) == (pytest.approx(0.7, rel=1e-10), pytest.approx(0.2, rel=1e-10))


# --------------------------------------------------------------------------------------------
# Scene validation
# --------------------------------------------------------------------------------------------


def _scene_with(block, effects=("elastic", "shear")):
    return {"n": 10, "stages": [
        {"effects": ["elastic"], "until": {"t": 1.0}},
        {"effects": list(effects), "shear": block, "until": {"t": 1.0}}]}


@pytest.mark.parametrize("block, where, words", [
    ({"rate": 1e-3, "gamma0": 1e-3, "omega": 0.1}, "stages[1].shear.rate", "not both"),
    ({"rate": 1e-3, "omega": 0.1}, "stages[1].shear.rate", "not both"),
    ({}, "stages[1].shear", "either rate"),
    ({"gamma0": 1e-3}, "stages[1].shear.omega", "needs omega"),
    ({"omega": 0.1}, "stages[1].shear.gamma0", "needs gamma0"),
    ({"gamma0": 1e-3, "omega": 0.0}, "stages[1].shear.omega", "greater than 0"),
    ({"gamma0": 0.0, "omega": 0.1}, "stages[1].shear.gamma0", "non-zero"),
    ({"rate": 0.0}, "stages[1].shear.rate", "non-zero"),
    ({"rate": "fast"}, "stages[1].shear.rate", "number"),
    ({"rate": 1e-3, "amplitude": 1.0}, "stages[1].shear.amplitude", "not permitted"),
])
def test_invalid_shear_blocks_are_rejected_naming_the_field(block, where, words):
    with pytest.raises(SceneError) as exc:
        load_scene(_scene_with(block))
    locs = [loc for loc, _ in exc.value.errors]
    assert where in locs, exc.value.errors
    assert words in str(exc.value)


def test_valid_shear_blocks_and_their_misplacement():
    steady = load_scene(_scene_with({"rate": -1e-3})).stages[1].shear
    osc = load_scene(_scene_with({"gamma0": 1e-3, "omega": 0.5})).stages[1].shear
    assert steady.steady and steady.rate == -1e-3
    assert not osc.steady and (osc.gamma0, osc.omega) == (1e-3, 0.5)
    with pytest.raises(SceneError) as exc:
        load_scene(_scene_with({"rate": 1e-3}, effects=("elastic",)))
    assert "stages[1].shear" in [loc for loc, _ in exc.value.errors]
    # listed without its block: refused when the stage is built (the scene model has no hook
    # for required effect blocks besides compress)
    bare = {"n": 10, "stages": [{"effects": ["shear"], "until": {"t": 1.0}}]}
    with pytest.raises(ValueError, match="shear: parameters missing"):
        foamlab.run(bare)


def test_strain_schedules_and_wrap():
    p = ShearParams(gamma0=2e-3, omega=0.3)
    consts = Constants(2, 1.0, 1.0, 1.0, 0.0, 0.0, 0.1, 0.0)
    eff = Shear(consts, p)
    eff.start(10.0, np.array([2.0, 1.0]), 0.4, None)
    assert eff.strain(10.0) == 0.4
    assert eff.strain(15.0) == pytest.approx(0.4 + 2e-3 * math.sin(1.5))
    assert eff.strain_rate(15.0) == pytest.approx(2e-3 * 0.3 * math.cos(1.5))
    eff2 = Shear(consts, p)
    eff2.load_state_dict(eff.state_dict())
    assert (eff2.t0, eff2.gamma_start) == (10.0, 0.4)
    box = np.array([2.0, 1.0])  # period Lx/Ly = 2: tilts in [-1, 1)
    assert wrap_tilt(0.99, box) == pytest.approx(0.99)
    assert wrap_tilt(1.01, box) == pytest.approx(-0.99)
    assert wrap_tilt(-3.5, box) == pytest.approx(0.5)
