"""The jamming study's figures (z − z_c, p and ⟨G0⟩ against Δφ, 2D and 3D, log–log with the
fitted lines): drawn from a jamming summary's points, only the points the fits use, the fitted
line at its stated slope and window; from the committed data in docs/data/jamming; and in
``foamlab reproduce``'s figures when its summary has a jamming study."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from foamlab.studies.reproduce import figures

DATA = Path(__file__).resolve().parents[2] / "docs" / "data" / "jamming"


def _point(dim, seed, dphi, *, jammed=True, converged=True, shear_stable=True, g0=None):
    return {"dim": dim, "n": 100, "seed": seed, "phi": 0.84 + dphi, "dphi": dphi,
            "jammed": jammed, "converged": converged, "z": 2 * dim + 3 * abs(dphi) ** 0.5,
            "pressure": 0.4 * abs(dphi), "g0": 0.3 * abs(dphi) ** 0.5 if g0 is None else g0,
            "gstar_unjammed": not jammed, "gstar_shear_stable": shear_stable}


def _fake_summary():
    good = [_point(2, s, d) for s in (1, 2) for d in (1e-3, 1e-2, 1e-1)]
    odd = [_point(2, 1, -2e-3, jammed=False),          # below φ_J
           _point(2, 2, 2e-3, converged=False),        # budget ran out
           _point(2, 1, 5e-3, shear_stable=False, g0=-0.01)]  # untrusted G0 only
    fit = {"value": 0.5, "stderr": 0.01, "prefactor": 3.0, "window": [1e-3, 1e-1]}
    return {"dims": {"2": {"dim": 2, "z_c": 4.0, "n": [100], "points": good + odd,
                           "exponents": {"z_excess": fit,
                                         "pressure": {**fit, "value": 1.0, "prefactor": 0.4},
                                         "g0": {**fit, "prefactor": 0.3}},
                           "literature": {"z_excess": 0.5, "pressure": 1.0, "g0": 0.5}}}}


def test_specs_draw_the_fitted_points_and_lines():
    specs = {s["name"]: s for s in figures.jamming_specs(_fake_summary())}
    assert list(specs) == list(figures.JAMMING_FIGURES)
    z = specs["jamming_z"]
    assert z["x"]["log"] and z["y"]["log"]
    pts = z["traces"][0]
    # the six good points and the untrusted-G0 one (its z is fine); not the unjammed or
    # unconverged ones
    assert sorted(pts["x"]) == sorted([1e-3, 1e-2, 1e-1] * 2 + [5e-3])
    assert np.allclose(pts["y"], [3 * x ** 0.5 for x in pts["x"]])
    fit = next(t for t in z["traces"] if t["name"].startswith("2D fit"))
    assert "0.500 ± 0.010" in fit["name"] and fit["dash"] == "dash"
    assert fit["x"][0] == pytest.approx(1e-3) and fit["x"][-1] == pytest.approx(1e-1)
    slope = math.log(fit["y"][-1] / fit["y"][0]) / math.log(fit["x"][-1] / fit["x"][0])
    assert slope == pytest.approx(0.5) and fit["y"][0] == pytest.approx(3.0 * 1e-3 ** 0.5)
    p = specs["jamming_p"]
    lit = next(t for t in p["traces"] if t["name"].startswith("literature"))
    slope = math.log(lit["y"][-1] / lit["y"][0]) / math.log(lit["x"][-1] / lit["x"][0])
    assert slope == pytest.approx(1.0)
    g0 = specs["jamming_g0"]
    assert sorted(g0["traces"][0]["x"]) == sorted([1e-3, 1e-2, 1e-1] * 2)  # trusted only
    means = g0["traces"][1]
    assert means["symbol"] == "diamond" and len(means["x"]) == 3
    assert np.allclose(means["y"], [0.3 * d ** 0.5 for d in (1e-3, 1e-2, 1e-1)])


@pytest.mark.parametrize("jam", [None, {}, {"skipped": "tiny"}, {"error": "x"},
                                 {"dims": {"2": {"dim": 2, "points": []}}}])
def test_no_jamming_points_no_figures(jam):
    assert figures.jamming_specs(jam) == []


def test_committed_data_give_both_dimensions_with_their_fits():
    doc = figures.load_jamming_data(DATA)
    specs = figures.jamming_specs(doc)
    assert [s["name"] for s in specs] == list(figures.JAMMING_FIGURES)
    for spec, q in zip(specs, ("z_excess", "pressure", "g0"), strict=True):
        for d in ("2", "3"):
            res = doc["dims"][d]
            fit = res["exponents"][q]
            line = next(t for t in spec["traces"] if t["name"].startswith(f"{d}D fit"))
            assert f"{fit['value']:.3f}" in line["name"]
            pts = next(t for t in spec["traces"] if t["name"].startswith(f"{d}D, N"))
            use = [p for p in res["points"] if p["jammed"] and p["converged"]
                   and p["dphi"] is not None and p["dphi"] > 0]
            if q == "g0":
                use = [p for p in use if p["gstar_shear_stable"] and p["g0"] > 0]
            assert len(pts["x"]) == len(use) > 20
            # the points the fit used lie inside the plotted points
            assert fit["n_points"] <= len(pts["x"])


def test_points_from_the_study_folder_when_the_summary_has_none(tmp_path):
    doc = json.loads((DATA / "summary.json").read_text())
    assert all("points" not in r for r in doc["dims"].values())
    assert figures.jamming_specs(doc) == []
    (tmp_path / "points_3d.csv").write_text((DATA / "points_3d.csv").read_text())
    specs = figures.jamming_specs(doc, tmp_path)
    names = [t["name"] for t in specs[0]["traces"]]
    assert any(n.startswith("3D, N = 500") for n in names)
    assert not any(n.startswith("2D") for n in names)


def test_redraw_command_for_the_jamming_data(tmp_path, capsys):
    assert figures.main(["--jamming", str(DATA), "--out", str(tmp_path / "f"),
                         "--no-png"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["html"] == [f"{n}.html" for n in figures.JAMMING_FIGURES]
    assert (tmp_path / "f" / "plotly.min.js").is_file()
    assert "cdn.plot.ly" not in (tmp_path / "f" / "jamming_g0.html").read_text()
    assert figures.main(["--jamming", str(tmp_path), "--out", str(tmp_path / "g")]) == 2


def test_reproduce_draws_the_jamming_figures_of_its_summary(tmp_path, monkeypatch):
    from foamlab.studies.reproduce import results

    jam = figures.load_jamming_data(DATA)
    monkeypatch.setattr(results, "_jamming", lambda *a, **k: jam)
    s = results.write_results(tmp_path, "quick", [], {}, png=False)
    assert {f"{n}.html" for n in figures.JAMMING_FIGURES} <= set(s["figures"]["html"])
    spec = json.loads((tmp_path / "figures" / "data" / "jamming_p.json").read_text())
    assert any(t["name"].startswith("3D fit") for t in spec["traces"])


def test_jamming_png_with_chromium(tmp_path):
    if figures.chromium() is None:
        pytest.skip("no Chromium: PNG is optional (the HTML figures are tested above)")
    assert figures.main(["--jamming", str(DATA), "--out", str(tmp_path)]) == 0
    for n in ("jamming-z", "jamming-p", "jamming-g0"):
        png = tmp_path / f"{n}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000
