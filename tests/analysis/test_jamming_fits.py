"""The jamming fits (foamlab.analysis.jamming) on synthetic data with a known φ_J and known
exponents: each rule recovers them, and says why where a fit is impossible."""

from __future__ import annotations

import json

import numpy as np
import pytest

from foamlab.analysis import jamming as ja

PHI_J = {1: 0.8420, 2: 0.8455, 3: 0.8390}


def _points(dim=2, noise=0.0, exps=(1.0, 0.5, 0.5), seed=0):
    """Three seeds, each with its own φ_J; p = 0.4 Δφ^a, z = 2D + 3 Δφ^b, G0 = 0.3 Δφ^c above,
    nothing below (p at the relaxation's residual level)."""
    rng = np.random.default_rng(seed)
    a, b, c = exps
    out = []
    for s, pj in PHI_J.items():
        pj = pj if dim == 2 else pj - 0.2
        for d in [-3e-3, -1e-3, 1e-3, 2.2e-3, 4.6e-3, 1e-2, 2.2e-2, 4.6e-2, 1e-1]:
            phi = pj + d
            jam = d > 0
            w = (1 + noise * rng.standard_normal(3)) if noise else np.ones(3)
            p = 0.4 * d**a * w[0] if jam else 1e-11
            out.append({
                "dim": dim, "seed": s, "n": 1000, "phi": phi, "pressure": p,
                "p_hat": 2 * p, "z": 2 * dim + 3 * d**b * w[1] if jam else 0.0,
                "g0": 0.3 * d**c * w[2] if jam else 0.0, "g_aff": 0.15,
                "gstar_converged": True, "gstar_unjammed": not jam,
                "gstar_shear_stable": True, "backbone": jam})
    for p in out:
        p["jammed"] = ja.is_jammed(p)
    return out


def test_exact_synthetic_data_recover_phi_j_and_exponents():
    res = ja.analyse_jamming(_points(), 2)
    for s, pj in PHI_J.items():
        got = res["per_seed"][str(s)]
        assert got["phi_j_pressure"]["value"] == pytest.approx(pj, abs=1e-9)
        assert got["phi_j_z"]["value"] == pytest.approx(pj, abs=1e-6)
        assert got["phi_j_z"]["b"]["value"] == pytest.approx(0.5, abs=1e-4)
    assert res["phi_j"]["pressure"]["value"] == pytest.approx(np.mean(list(PHI_J.values())))
    sd = np.std(list(PHI_J.values()), ddof=1) / np.sqrt(3)
    assert res["phi_j"]["pressure"]["stderr"] == pytest.approx(sd)
    ex = res["exponents"]
    assert ex["pressure"]["value"] == pytest.approx(1.0, abs=1e-9)
    assert ex["z_excess"]["value"] == pytest.approx(0.5, abs=1e-9)
    assert ex["g0"]["value"] == pytest.approx(0.5, abs=1e-9)
    # p = 0.4 dphi, p_hat = 2 p: against p_hat the same exponents, no phi_J needed
    assert ex["z_excess_vs_p"]["value"] == pytest.approx(0.5, abs=1e-9)
    assert ex["g0_vs_p"]["value"] == pytest.approx(0.5, abs=1e-9)
    assert ex["pressure"]["n_points"] == 21  # 7 jammed points per seed, all in the window
    assert res["n_jammed"] == 21 and res["n_points"] == 27
    json.dumps(res)  # JSON-able


def test_noisy_synthetic_data_recover_exponents_within_their_errors():
    exps = (1.0, 0.5, 0.5)
    res = ja.analyse_jamming(_points(noise=0.05, seed=3), 2)
    for key, want in zip(("pressure", "z_excess", "g0"), exps, strict=True):
        f = res["exponents"][key]
        assert f["stderr"] > 0
        assert abs(f["value"] - want) < 4 * f["stderr"] + 0.02, (key, f)
    assert abs(res["phi_j"]["z"]["value"] - np.mean(list(PHI_J.values()))) < 3e-3


def test_other_exponents_are_measured_not_assumed():
    res = ja.analyse_jamming(_points(exps=(1.0, 0.8, 0.3), dim=3), 3)
    assert res["z_c"] == 6
    ex = res["exponents"]
    assert ex["pressure"]["value"] == pytest.approx(1.0, abs=1e-9)
    assert ex["z_excess"]["value"] == pytest.approx(0.8, abs=1e-9)
    assert ex["g0"]["value"] == pytest.approx(0.3, abs=1e-9)
    assert res["phi_j"]["z"]["value"] == pytest.approx(np.mean(list(PHI_J.values())) - 0.2,
                                                       abs=1e-6)
    # a p that is not linear: the linear rule misplaces phi_J, and the exponent shows it
    res = ja.analyse_jamming(_points(exps=(1.5, 0.5, 0.5)), 2)
    assert res["exponents"]["pressure"]["value"] != pytest.approx(1.0, abs=0.05)


def test_untrusted_g0_records_are_counted_not_used():
    pts = _points()
    bad = [p for p in pts if p["jammed"]][:3]
    bad[0]["gstar_converged"] = False
    bad[1]["gstar_shear_stable"] = False
    bad[1]["g0"] = -1.0
    bad[2]["g0"] = None
    res = ja.analyse_jamming(pts, 2)
    g = res["exponents"]["g0"]
    assert g["excluded"] == {"not_converged": 1, "shear_unstable": 1, "no_record": 1}
    assert g["n_points"] == 21 - 3
    assert g["value"] == pytest.approx(0.5, abs=1e-9)


def test_fits_say_why_they_cannot_fit():
    f = ja.fit_phi_j_pressure([0.85], [1e-3])
    assert f["value"] is None and "at least 2" in f["reason"]
    f = ja.fit_phi_j_pressure([0.85, 0.86, 0.87], [3e-3, 2e-3, 1e-3])
    assert f["value"] is None and "does not increase" in f["reason"]
    f = ja.fit_phi_j_z([0.85, 0.86], [4.1, 4.2], 2)
    assert f["value"] is None and "at least 4" in f["reason"]
    f = ja.fit_power_law([1e-2, 2e-2], [1.0, 2.0])
    assert f["value"] is None and "at least 3" in f["reason"]
    res = ja.analyse_jamming([p for p in _points() if not p["jammed"]], 2)
    assert res["phi_j"]["pressure"]["value"] is None
    assert res["exponents"]["pressure"]["value"] is None


def test_jammed_rule():
    base = {"p_hat": 1e-3, "gstar_unjammed": False, "backbone": True}
    assert ja.is_jammed(base)
    assert not ja.is_jammed({**base, "p_hat": 1e-9})  # residual pressure of a relaxed state
    assert not ja.is_jammed({**base, "gstar_unjammed": True})
    assert not ja.is_jammed({**base, "backbone": False})
    assert not ja.is_jammed({**base, "p_hat": float("nan")})


def test_pressure_window_rule_uses_only_the_points_near_jamming():
    phi = np.array([0.84, 0.845, 0.85, 0.9, 0.95])
    p = np.where(phi < 0.86, 0.5 * (phi - 0.835), 5.0 * (phi - 0.835))  # kink far above
    f = ja.fit_phi_j_pressure(phi, p, window=0.02)
    assert f["value"] == pytest.approx(0.835, abs=1e-12)
    assert f["n_points"] == 3 and f["window"] == [0.84, 0.85]


def test_points_csv_has_a_header_and_a_row_per_point():
    res = ja.analyse_jamming(_points(), 2)
    lines = ja.points_csv(res["points"]).splitlines()
    assert lines[0].split(",") == list(ja.POINT_FIELDS)
    assert len(lines) == 1 + 27


def test_binned_fit_is_the_exponent_of_the_mean_with_a_tail_towards_zero():
    # per x: values c x^0.5 (1 - w) and c x^0.5 (1 + w) with w growing towards small x, so a
    # tail towards 0 there: the mean is exactly c x^0.5, the log of each point is not
    x = np.repeat(np.logspace(-3, -1, 9), 2)
    w = np.where(np.arange(x.size) % 2 == 0, -1.0, 1.0) * 0.95 * (1 - 0.5 * (np.log10(x) + 3))
    y = 0.3 * np.sqrt(x) * (1 + w)
    f = ja.fit_power_law(x, y, np.arange(x.size) % 3, xmin=5e-4, xmax=0.2, bins_per_decade=4)
    assert f["value"] == pytest.approx(0.5, abs=1e-9) and f["n_bins"] == 9
    naive = ja.fit_power_law(x, y, xmin=5e-4, xmax=0.2)
    assert naive["value"] > 0.6  # the points near 0 at small x pull log y down
    y[0] = -1e-3  # a negative value counts in its bin's mean
    f = ja.fit_power_law(x, y, xmin=5e-4, xmax=0.2, bins_per_decade=4)
    assert f["n_points"] == x.size and f["value"] != pytest.approx(0.5, abs=1e-6)
