"""Compress effect: the affine box ramp reaches its target phi exactly at the end of its
stage, moves bubbles with the affine flow, keeps the gas, and is the only effect that lets a
stage go without a stop condition."""

import math

import numpy as np
import pytest

import foamlab
from foamlab.engine.geometry import volume_of
from foamlab.scene import SceneError, load_scene

from .helpers import explicit_scene


def _loose(dim, n=40, seed=3):
    """n non-touching bubbles at phi ~ 0.2 in a unit box."""
    rng = np.random.default_rng(seed)
    rad = rng.uniform(0.02, 0.03, n) * (1.0 if dim == 2 else 2.0)
    x = rng.uniform(0.0, 1.0, (n, dim))
    return [1.0] * dim, x, rad


@pytest.mark.parametrize(("dim", "phi_target"), [(2, 0.35), (3, 0.3), (2, 0.01)])
def test_reaches_the_target_phi_at_the_end_of_its_stage_with_the_gas_unchanged(dim, phi_target):
    box, x, rad = _loose(dim)
    phi0 = float(volume_of(rad, dim).sum())  # unit box
    rate = 2.0
    sc = explicit_scene(box, x, rad, [{"effects": ["compress"],
                                       "compress": {"phi_target": phi_target, "rate": rate}}],
                        integrator={"method": "pc2", "tol": 1e-6},
                        output={"series_dt": 0.5, "snapshots": 2})
    res = foamlab.run(sc)
    stage = res.summary["stages"][0]
    assert res.summary["ok"] and stage["stop"] == "compressed"
    # |dLx/dt| = rate <R_in> from Lx = 1 to Lx = (phi0 / phi_target)^(1/dim)
    lx_end = (phi0 / phi_target) ** (1.0 / dim)
    duration = abs(lx_end - 1.0) / (rate * float(rad.mean()))
    assert stage["t_end"] == pytest.approx(duration, rel=1e-12)
    assert res.series["phi"][-1] == pytest.approx(phi_target, rel=1e-12)
    assert res.series["t"][-1] == stage["t_end"]
    np.testing.assert_allclose(res.snapshots[-1]["box"], lx_end, rtol=1e-12)
    # phi changes monotonically towards the target, the gas not at all
    phi = res.series["phi"]
    assert np.all(np.diff(phi) > 0) if phi_target > phi0 else np.all(np.diff(phi) < 0)
    assert np.all(res.series["total_gas"] == res.series["total_gas"][0])


def test_positions_follow_the_affine_flow():
    """Without forces, dx/dt = (dL/dt / L) x keeps every bubble's fractional coordinates."""
    box, x, rad = _loose(2)
    sc = explicit_scene(box, x, rad, [{"effects": ["compress"],
                                       "compress": {"phi_target": 0.4, "rate": 1.0}}],
                        integrator={"method": "euler", "dt": 0.05})
    res = foamlab.run(sc)
    first, last = res.snapshots[0], res.snapshots[-1]
    frac0 = first["positions"] / first["box"]
    frac1 = last["positions"] / last["box"]
    diff = (frac1 - frac0 + 0.5) % 1.0 - 0.5
    assert np.abs(diff).max() < 1e-12
    np.testing.assert_array_equal(last["radii"], first["radii"])


def test_the_target_defaults_to_the_scene_phi_and_placement_uses_phi_start():
    sc = {"n": 150, "phi": 0.8, "seed": 2,
          "stages": [{"effects": ["elastic", "compress"],
                      "compress": {"phi_start": 0.3, "rate": 2.0}}],
          "output": {"snapshots": 2}}
    scene = load_scene(sc)
    assert scene.placement_phi() == 0.3
    res = foamlab.run(scene)
    assert res.series["phi"][0] == pytest.approx(0.3, rel=1e-12)
    assert res.series["phi"][-1] == pytest.approx(0.8, rel=1e-12)
    assert res.summary["stages"][0]["stop"] == "compressed"
    total = res.series["total_gas"]
    assert np.abs(total - total[0]).max() <= 1e-15 * total[0]


def test_only_a_stage_that_ends_itself_may_omit_until():
    load_scene({"stages": [{"effects": ["elastic", "compress"]}]})
    with pytest.raises(SceneError) as err:
        load_scene({"stages": [{"effects": ["elastic"]}]})
    assert err.value.errors[0][0] == "stages[0].until"
    with pytest.raises(SceneError) as err:
        load_scene({"stages": [{"effects": ["elastic"], "until": {"t": 1}},
                               {"effects": ["compress"], "compress": {"phi_start": 0.5}}]})
    assert err.value.errors[0][0] == "stages[1].compress.phi_start"


def test_an_earlier_time_limit_ends_the_stage_before_the_target():
    box, x, rad = _loose(2)
    sc = explicit_scene(box, x, rad, [{"effects": ["compress"],
                                       "compress": {"phi_target": 0.4, "rate": 1.0},
                                       "until": {"t": 3.0}}])
    res = foamlab.run(sc)
    assert res.summary["stages"][0]["stop"] == "t"
    assert res.summary["t_end"] == pytest.approx(3.0, rel=1e-14)
    phi0 = float(volume_of(rad, 2).sum())
    lx = 1.0 - 3.0 * float(rad.mean())  # shrinking at rate <R_in> per unit time
    assert res.series["phi"][-1] == pytest.approx(phi0 / lx**2, rel=1e-12)
    assert not math.isclose(res.series["phi"][-1], 0.4)
