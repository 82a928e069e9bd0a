"""``foamlab reproduce``: bad arguments exit 2 naming the option; a tiny variant of the study
(``--tiny``, tests only) runs end to end into summary.json, the claims and the figures; a
rerun resumes (finished points are not run again, an unfinished one is)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import os

import pytest

from foamlab.cli.main import main
from foamlab.studies.reproduce import claims as C
from foamlab.studies.reproduce import figures, study_plan

SUMMARY_KEYS = {"schema", "kind", "mode", "paper", "parameters", "sweeps", "analysis",
                "jamming", "claims", "claims_agree", "quasistatic_comparison", "figures",
                "timing", "partial"}
CLAIM_KEYS = {"id", "claim", "paper", "ours", "agree", "criterion", "source", "note"}
FIGURE_NAMES = {"radius", "number", "area", "coordination", "tau_c", "radius_pdf", "gstar",
                "tau_r", "tau_r_collapse"}


def reproduce(out, *extra) -> int:
    return main(["reproduce", "--tiny", "--out", str(out), "--workers", "2", "--no-png",
                 *extra])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "study"
    rc = reproduce(out)
    return out, rc


def test_bad_arguments_exit_2_naming_the_option(tmp_path, capsys):
    assert reproduce(tmp_path / "a", "--workers", "0") == 2
    assert "--workers" in capsys.readouterr().err
    assert reproduce(tmp_path / "b", "--seeds", "0") == 2
    assert "--seeds" in capsys.readouterr().err
    assert reproduce(tmp_path / "c", "--seeds", "51") == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "d"), "--scheduler", " "]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "e"), "--workers", "2", "--scheduler",
                 "tcp://127.0.0.1:1"]) == 2
    assert "--workers and --scheduler" in capsys.readouterr().err
    assert main(["reproduce", "--quick"]) == 2  # --out is required (argparse)
    afile = tmp_path / "file"
    afile.write_text("x")
    assert reproduce(afile) == 2
    assert "not a folder" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    assert reproduce(other) == 2
    assert "reproduce.json" in capsys.readouterr().err
    assert (other / "mine.txt").read_text() == "keep"
    assert not any((tmp_path / n).exists() for n in "abcde")  # nothing was written


def test_unreachable_scheduler_exits_2(tmp_path, capsys):
    rc = main(["reproduce", "--tiny", "--out", str(tmp_path / "s"), "--scheduler",
               "tcp://127.0.0.1:1", "--no-png", "--quiet"])
    assert rc == 2
    assert "--scheduler" in capsys.readouterr().err


def test_the_tiny_study_writes_summary_claims_and_figures(tiny):
    out, rc = tiny
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["mode"] == "tiny"
    sw = s["parameters"]["sweeps"][0]
    assert (sw["n"], sw["epsilon"], sw["phi"], sw["seeds"]) == (60, 0.01, [0.88, 0.95], [1, 2])
    assert s["parameters"]["versions"]["foamlab"]
    assert s["timing"]["points_run"] == {"main": 4}
    assert s["timing"]["per_sweep"]["main"]["points"] == 4
    assert s["sweeps"]["main"] == {"folder": "sweeps/main", "points": 4, "completed": 4,
                                   "failed": [], "not_run": 0}
    assert s["partial"] is None
    main_an = s["analysis"]["main"]
    assert main_an["kind"] == "runs" and main_an["n_runs"] == 4
    assert [g["key"] for g in main_an["groups"]] == [0.88, 0.95]
    ids = [c["id"] for c in s["claims"]]
    assert {"induction", "alpha_near_jamming", "alpha_trend", "phi_c", "beta_R2",
            "beta_N_half", "z_above", "pdf_self_similar", "gstar_plateaus", "gstar_sqrt",
            "tau_r_age", "tau_r_collapse"} <= set(ids)
    for c in s["claims"]:
        assert CLAIM_KEYS <= set(c), c
        assert c["agree"] in (True, False, None)
    # the fine scan is full mode only: those claims are undecided and say why
    fine = next(c for c in s["claims"] if c["id"] == "z_fine_below")
    assert fine["agree"] is None and "full mode" in fine["note"]
    assert s["claims_agree"]["true"] + s["claims_agree"]["false"] + \
        s["claims_agree"]["null"] == len(s["claims"])
    assert s["jamming"] == {"skipped": "the tiny test study runs no jamming study"}
    figs = out / "figures"
    assert {f"{n}.html" for n in FIGURE_NAMES} <= set(s["figures"]["html"])
    assert (figs / "plotly.min.js").stat().st_size > 1_000_000  # the package's bundled copy
    page = (figs / "radius.html").read_text()
    assert 'src="plotly.min.js"' in page and "cdn" not in page.lower()
    spec = json.loads((figs / "data" / "radius.json").read_text())
    assert {t["name"] for t in spec["traces"]} >= {"φ = 0.88", "φ = 0.95"}
    assert s["figures"]["png"] == [] and s["figures"]["png_note"] == "PNG not asked for"
    small = json.loads((out / "claims.json").read_text())
    assert small["claims"] == s["claims"] and small["mode"] == "tiny"
    md = (out / "claims.md").read_text().splitlines()
    assert len([r for r in md if r.startswith("| ") and "(`" in r]) == len(s["claims"])
    table = json.loads((out / "sweeps" / "main" / "sweep.json").read_text())
    assert [r["status"] for r in table["points"]] == ["completed"] * 4


def test_a_rerun_skips_finished_points_and_runs_an_unfinished_one(tiny, capsys):
    out, _ = tiny
    points = sorted((out / "sweeps" / "main" / "points").iterdir())
    before = {p.name: os.stat(p / "summary.json").st_mtime_ns for p in points}
    capsys.readouterr()
    assert reproduce(out) == 0
    assert "4 points, 4 already done, 0 to run" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["timing"]["points_run"] == {"main": 0}
    assert {p.name: os.stat(p / "summary.json").st_mtime_ns for p in points} == before
    # a point run by an older version, whose scene.json lacks a field added since (at its
    # default): still this point, not run again
    old = json.loads((points[0] / "scene.json").read_text())
    del old["integrator"]["quasistatic"]["polish_force"]
    (points[0] / "scene.json").write_text(json.dumps(old))
    assert reproduce(out) == 0
    assert "4 points, 4 already done, 0 to run" in capsys.readouterr().err
    # ... but a stored scene that differs in a value is another point: it runs again
    old["integrator"]["quasistatic"]["polish_force"] = 0.5
    (points[0] / "scene.json").write_text(json.dumps(old))
    assert reproduce(out) == 0
    assert "4 points, 3 already done, 1 to run" in capsys.readouterr().err
    before[points[0].name] = os.stat(points[0] / "summary.json").st_mtime_ns
    # an interrupted point (no summary.json: a run writes it last) runs again, alone
    (points[1] / "summary.json").unlink()
    assert reproduce(out) == 0
    err = capsys.readouterr().err
    assert "4 points, 3 already done, 1 to run" in err and points[1].name in err
    after = {p.name: os.stat(p / "summary.json").st_mtime_ns for p in points}
    assert {k: v for k, v in after.items() if k != points[1].name} == \
        {k: v for k, v in before.items() if k != points[1].name}
    # --report-only: the summary from the finished points; an unfinished one is left alone
    (points[2] / "summary.json").unlink()
    partial_series = (points[2] / "series.csv").read_bytes()
    capsys.readouterr()
    assert reproduce(out, "--report-only") == 0
    err = capsys.readouterr().err
    assert "main: 3 of 4 points finished" in err
    assert (points[2] / "series.csv").read_bytes() == partial_series  # not removed, not run
    assert not (points[2] / "summary.json").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] == {"points_not_finished": {"main": 1}, "total": 1}
    assert s["sweeps"]["main"]["not_run"] == 1 and s["sweeps"]["main"]["failed"] == []
    assert s["analysis"]["main"]["n_runs"] == 3
    assert json.loads((out / "claims.json").read_text())["partial"]["total"] == 1
    table = json.loads((out / "sweeps" / "main" / "sweep.json").read_text())
    assert [r["status"] for r in table["points"]] == ["completed"] * 4  # the run's own table
    assert reproduce(out, "--report-only", "--force") == 2
    assert "--report-only and --force" in capsys.readouterr().err
    assert reproduce(out.parent / "elsewhere", "--report-only") == 2
    assert "holds no reproduce.json" in capsys.readouterr().err
    assert reproduce(out, "--report-only", "--seeds", "1") == 2
    assert "another plan" in capsys.readouterr().err
    assert reproduce(out) == 0  # the real run finishes the point
    assert "4 points, 3 already done, 1 to run" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["partial"] is None
    # another plan in the same folder is refused, naming the options; --force starts again
    assert reproduce(out, "--seeds", "1") == 2
    assert "another plan" in capsys.readouterr().err
    assert (points[0] / "summary.json").is_file()


def test_claims_table_markdown(tmp_path, capsys):
    from foamlab.studies.reproduce.table import claims_markdown, fmt_ours
    from foamlab.studies.reproduce.table import main as table_main

    claims = [
        C.claim("alpha_near_jamming", "α ≈ 0.45", 0.45,
                [{"phi": 0.878, "value": 0.1367, "stderr": 0.02236, "n": 1, "agree": False},
                 {"phi": 0.9, "value": 0.357, "stderr": 0.0537, "n": 2, "agree": True}],
                False, "rule", "main"),
        C.claim("phi_c", "φc | 0.873", 0.873, {"value": 0.8658, "stderr": 0.00384}, True,
                "rule", "main"),
        C.claim("z_fine_above", "z above", "all runs", [], None, "rule", "fine",
                note="needs the fine scan"),
        C.claim("gstar_age", "G′ falls", {"G0_slope": -0.45, "G2_slope": 0.0},
                {"G0_slope": {"value": -0.91, "stderr": 0.23}}, True, "rule", "mechanics"),
    ]
    md = claims_markdown(claims)
    rows = [r for r in md.splitlines() if r.startswith("| ") and "(`" in r]
    assert len(rows) == 4
    assert "φ = 0.878: 0.137 ± 0.022 (n = 1)<br>φ = 0.9: 0.357 ± 0.054 (n = 2)" in rows[0]
    assert rows[0].count("**disagree**") == 1 and "| agree |" in rows[1]
    assert "φc \\| 0.873" in rows[1]  # a '|' in a cell is escaped, the row keeps 5 cells
    assert "not measured | undecided | needs the fine scan" in rows[2]
    assert "G0_slope -0.45, G2_slope 0" in rows[3] and "G0_slope -0.91 ± 0.23" in rows[3]
    assert md.rstrip().endswith("4 claims: 2 agree, 1 disagree, 1 undecided.")
    assert fmt_ours({"value": None, "reason": "two φ"}) == "no value (two φ)"
    # the command: from a folder's claims.json, and bad input exits 2 naming the file
    (tmp_path / "claims.json").write_text(json.dumps({"claims": claims}))
    assert table_main([str(tmp_path)]) == 0
    assert capsys.readouterr().out == md
    (tmp_path / "bad.json").write_text("{")
    assert table_main([str(tmp_path / "bad.json")]) == 2
    assert "bad.json: not valid JSON" in capsys.readouterr().err
    assert table_main([str(tmp_path / "none.json")]) == 2
    assert "none.json: cannot be read" in capsys.readouterr().err


def test_plan_sizes():
    full = {s.name: s for s in study_plan("full")}
    assert list(full) == ["main", "gstar", "fine", "quasistatic"]
    assert full["main"].grid == {"phi": [0.86, 0.87, 0.88, 0.9, 0.95], "seed": [1, 2, 3]}
    assert full["main"].base["n"] == 3000 and full["main"].base["physics"]["epsilon"] == 1e-3
    assert full["main"].base["stages"][2]["until"] == {"n_below": 300, "t_star": 100}
    assert full["fine"].grid["phi"] == [0.87, 0.871, 0.872, 0.873, 0.874, 0.875, 0.876,
                                        0.877, 0.878, 0.879, 0.88]
    assert full["fine"].base["stages"][2]["until"]["t_star"] == 1000
    assert 0.878 in full["gstar"].grid["phi"]
    assert full["quasistatic"].grid["integrator.method"] == ["pc2", "quasistatic"]
    quick = study_plan("quick")
    assert [s.name for s in quick] == ["main"] and quick[0].grid["seed"] == [1, 2]
    with pytest.raises(ValueError, match="--seeds"):
        study_plan("full", 0)
    # every point of every mode is a valid scene (what the command runs)
    from foamlab.studies.sweep import expand_scenes

    counts = {(m, s.name): len(expand_scenes(s.base, s.grid))
              for m in ("full", "quick", "tiny") for s in study_plan(m)}
    assert counts == {("full", "main"): 15, ("full", "fine"): 33, ("full", "gstar"): 6,
                      ("full", "quasistatic"): 4, ("quick", "main"): 8, ("tiny", "main"): 4}
    qs = expand_scenes(full["quasistatic"].base, full["quasistatic"].grid)
    assert [s.integrator.method for _, s in qs] == ["pc2", "quasistatic"] * 2
    assert all(s.n == 300 for _, s in qs)
    assert expand_scenes(full["fine"].base, full["fine"].grid)[0][1].probes.gstar is None


def _run(phi, alpha, window, tau_c, stderr=0.01, n_ratio=1.0, a_ratio=1.0):
    w = list(window) if window else None
    cons = {k: {"value": None if alpha is None else q * alpha, "stderr": 0.01}
            for k, q in (("alpha_N", n_ratio), ("alpha_A", a_ratio))}
    return {"phi": phi, "alpha": {"value": alpha, "stderr": stderr, "window": w},
            "tau_c": {"R2": {"value": tau_c}}, "consistency": cons}


def test_consistency_claims_count_only_runs_in_the_scaling_state():
    runs = [_run(0.87, 0.3, (10, 40), 200, a_ratio=-2.0),  # before τc: ⟨A⟩ still falling
            _run(0.9, 0.45, (10, 60), 30, a_ratio=1.02, n_ratio=0.97),
            _run(0.9, 0.44, (12, 70), 32, a_ratio=0.98, n_ratio=1.03)]
    an = {"groups": [{"key": p, "n_runs": 1, "alpha": {"value": 0.4, "stderr": 0.01},
                      "alpha_A": {"value": -0.8, "stderr": 0.1} if p == 0.87 else
                      {"value": 0.4, "stderr": 0.01}, "alpha_N": {"value": 0.4, "stderr": 0.01},
                      "z": {"runs_below": 0}} for p in (0.87, 0.9)], "runs": runs}
    rows = C.build_claims({"main": an}, [], None, "quick")
    a = next(c for c in rows if c["id"] == "A_scaling")
    by = {d["phi"]: d for d in a["ours"]}
    assert by[0.87]["n"] == 0 and by[0.87]["agree"] is None  # no run in the scaling state
    assert by[0.87]["all_runs"]["value"] == pytest.approx(-2.0)  # reported, not judged
    assert by[0.9]["value"] == pytest.approx(1.0) and by[0.9]["n"] == 2
    assert by[0.9]["stderr"] == pytest.approx(0.02)  # std 0.0283 / √2
    assert a["agree"] is None and "φ = 0.87: 1 of 1" in a["note"]
    n = next(c for c in rows if c["id"] == "N_scaling")
    assert {d["phi"]: d["value"] for d in n["ours"]}[0.9] == pytest.approx(1.0)
    runs[0] = _run(0.87, 0.3, (10, 400), 200, a_ratio=0.5)  # in the scaling state, off by ½
    rows = C.build_claims({"main": {**an, "runs": runs}}, [], None, "quick")
    assert next(c for c in rows if c["id"] == "A_scaling")["agree"] is False


def test_alpha_claims_count_only_runs_in_the_scaling_state():
    runs = [_run(0.88, 0.34, (14, 50), 75), _run(0.88, 0.33, (14, 60), 80),  # before τc
            _run(0.88, 0.46, (90, 400), 75), _run(0.88, 0.44, (100, 500), 80),
            _run(0.9, 0.40, (11, 28), 37), _run(0.9, 0.43, (14, 45), 38),
            _run(0.9, None, None, None), _run(0.95, 0.52, (5, 40), None)]  # no τc: left out
    got = C.scaling_alpha({"runs": runs})
    assert got[0.88]["value"] == pytest.approx(0.45) and got[0.88]["n"] == 2
    assert got[0.88]["stderr"] == pytest.approx(0.01)  # std 0.01414 / √2
    assert got[0.88]["n_before_tau_c"] == 2 and got[0.88]["alpha_all"]["n"] == 4
    assert got[0.9]["n"] == 1 and got[0.9]["value"] == 0.43 and got[0.9]["stderr"] == 0.01
    assert got[0.9]["n_runs"] == 3 and got[0.9]["n_with_window"] == 2
    assert got[0.95]["n"] == 0 and got[0.95]["value"] is None
    rows = C.build_claims({"main": {"groups": [], "runs": runs}}, [], None, "quick")
    near = next(c for c in rows if c["id"] == "alpha_near_jamming")
    assert near["agree"] is True and [d["phi"] for d in near["ours"]] == [0.88, 0.9]
    assert "φ = 0.88: 2 of 4" in near["note"] and "φ = 0.9: 1 of 2" in near["note"]
    trend = next(c for c in rows if c["id"] == "alpha_trend")
    assert trend["agree"] is None  # no run at 0.95 reached τc: it cannot decide
    # in full mode the fine scan's runs join main's (analysis all_phi)
    rows = C.build_claims({"main": {"groups": [], "runs": runs[4:]},
                           "all_phi": {"groups": [], "runs": runs}}, [], None, "full")
    near = next(c for c in rows if c["id"] == "alpha_near_jamming")
    assert near["ours"][0]["phi"] == 0.88 and near["source"].startswith("all_phi")


def test_z_dip_checks_smoothed_and_relaxed_readings():
    import numpy as np

    t = np.arange(0, 100.01, 0.1)
    z = np.where(t < 40, 4.3, 3.7)
    z[(t > 20) & (t < 20.5)] = 3.5  # a short excursion below: the first row, not the curve
    g = [{"t_star_target": a, "converged": True, "unjammed": a >= 50} for a in (1, 10, 50, 100)]
    g.append({"t_star_target": 20, "converged": False, "unjammed": True})  # not a minimum
    runs = [{"seed": 1, "series": {"t_star": t, "z": z}, "gstar": g},
            {"seed": 2, "series": {"t_star": t, "z": np.full_like(t, 4.2)}, "gstar": g[:2]}]
    got = C.z_dip_checks(runs)
    # the mean over the preceding 10 t* first falls below 4 half way into the drop: t* = 45
    assert got["first_below_smoothed"]["value"] == pytest.approx(45.0, abs=0.11)
    assert got["first_below_smoothed"]["n"] == 1
    rel = got["relaxed"]
    assert rel["first_unjammed_age"]["value"] == 50 and rel["last_jammed_age"]["value"] == 10
    assert rel["runs"][0]["jammed_ages"] == [1.0, 10.0]
    assert rel["runs"][0]["unjammed_ages"] == [50.0, 100.0]
    assert rel["runs"][1]["unjammed_ages"] == [] and rel["first_unjammed_age"]["n"] == 1


def test_fine_scan_z_claims_read_z_as_a_curve_too():
    import numpy as np

    t = np.arange(0, 1000.01, 0.1)
    dips = np.where((t > 300) & (t < 302), 3.9, 4.2)        # one short dip: rows, not a curve
    swings = np.where((t > 100) & (t < 400), 3.8, 4.2)       # below for 300 t*, then back
    runs = [{"sweep": "fine", "phi": p, "seed": 1, "method": "pc2", "gstar": [], "pdfs": [],
             "series": {"t_star": t, "z": z}} for p, z in ((0.878, dips), (0.874, swings))]
    a = C.smoothed_z_crossings(runs[0])
    assert a["first_below"] is None and a["returns_above"] is False and a["fraction_below"] == 0
    b = C.smoothed_z_crossings(runs[1])
    assert b["first_below"] == pytest.approx(105.0, abs=0.11) and b["returns_above"] is True
    assert b["fraction_below"] == pytest.approx(300 / 990, abs=2e-3)
    fine = {"groups": [{"key": p, "n_runs": 1, "z": {"runs_below": 1, "runs_returning": 1,
                                                     "first_below": {"value": v}}}
                       for p, v in ((0.874, 100.1), (0.878, 300.1))]}
    rows = C.build_claims({"main": {"groups": [], "runs": []}, "fine": fine}, runs, None, "full")
    above = next(c for c in rows if c["id"] == "z_fine_above")
    assert above["agree"] is False  # the verdict reads rows: one row below is below
    assert above["ours"][0]["smoothed"]["runs_below"] == 0
    between = next(c for c in rows if c["id"] == "z_fine_between")
    assert between["ours"][0]["smoothed"]["runs_returning"] == 1


def test_crossover_slope_binned_by_plateau_ratio():
    import numpy as np

    w = np.logspace(-4, 2, 61)

    def spectrum(g0, ga, tau):  # a crossover G0 -> G_aff through an omega^(1/2) regime
        x = (w * tau) ** 0.5
        gp = g0 + (ga - g0) * x / (1 + x)
        return {"omega": w.tolist(), "g_prime": gp.tolist(), "g0": g0, "g_aff": ga,
                "converged": True, "unjammed": False, "shear_stable": True, "tau_r": 1.0}

    runs = [{"phi": 0.9, "gstar": [spectrum(1.0, 5.0, 1.0), spectrum(1.0, 6.0, 3.0)]},
            {"phi": 0.875, "gstar": [spectrum(0.01, 5.0, 1.0)]},
            {"phi": 0.88, "gstar": [{**spectrum(0.1, 5.0, 1.0), "converged": False}]}]
    got = C.crossover_by_ratio(runs)
    assert [b["ratio"] for b in got] == [[3.0, 10.0], [100.0, 1000.0]]
    assert got[0]["n"] == 2 and got[0]["phis"] == [0.9] and got[1]["n"] == 1
    # plateaus far apart: the slope at √(G0 G_aff) tends to the ω^½ of the crossover
    assert got[1]["slope"]["value"] == pytest.approx(0.5, abs=0.06)  # on a 0.1-decade grid
    assert got[0]["slope"]["value"] < got[1]["slope"]["value"] - 0.1


def test_beta_with_phi_c_held_at_the_papers_value():
    phi = [0.87, 0.875, 0.88, 0.90, 0.95]
    tau = [40.0] + [3.0 * (p - 0.873) ** -0.45 for p in phi[1:]]
    got = C.beta_at_phi_c(phi, tau)
    assert got["value"] == pytest.approx(0.45, abs=1e-12) and got["phi"] == phi[1:]
    assert got["stderr"] == pytest.approx(0.0, abs=1e-9)  # an exact power law
    assert all(x["beta"] == pytest.approx(0.45) for x in got["local"])
    assert C.beta_at_phi_c([0.87, 0.88], [40.0, 10.0])["value"] is None


def test_collapse_claim_readings_and_its_error():
    import numpy as np

    from foamlab.analysis.runs import tau_r_collapse

    runs = []
    for phi in (0.875, 0.88, 0.90, 0.95):  # τr independent of φ in the induction, t* < 10
        tc = (phi - 0.873) ** -0.55
        for seed in (1, 2):
            t = np.geomspace(1, 100, 7) * (1 + 0.01 * seed)
            tau = np.where(t < 10, 0.03, 0.01 * tc * (t / tc) / (1 + t / tc) ** 0.55)
            runs.append({"phi": phi, "seed": seed, "alpha": {"window": [10.0, 100.0]},
                         "tau_r": {"records": [{"t_star": a, "tau_r": b, "tau_r_t_star": b}
                                               for a, b in zip(t, tau, strict=True)]}})
    keyed = [(p, [r for r in runs if r["phi"] == p]) for p in (0.875, 0.88, 0.90, 0.95)]
    col = tau_r_collapse(keyed, 0.870)
    mech = {"groups": [], "runs": runs, "across": {"tau_r_collapse": col}}
    rows = C.build_claims({"main": mech, "mechanics": mech}, [], None, "quick")
    got = next(c for c in rows if c["id"] == "tau_r_collapse")
    ours = got["ours"]
    assert ours["value"] == col["value"] and ours["phi_c"] == 0.870
    assert ours["stderr"] == max(col["stderr"], col["bootstrap"]["stderr"])
    # the verdict's all-ages reading is pulled down by the induction; the others are not
    assert ours["value"] < 0.4 and got["agree"] is False
    late = ours["at_paper_phi_c"]["after_induction"]
    assert late["value"] == pytest.approx(0.55, abs=0.03) and late["phi_c"] == 0.873
    assert ours["after_induction"]["phi_c"] == 0.870
    assert ours["at_paper_phi_c"]["all_ages"]["n_points"] > late["n_points"]


def test_pdf_claim_counts_only_runs_in_the_scaling_state():
    def with_ks(r, similar, d):
        return {**r, "radius_pdf": {"ks": {"value": d, "self_similar": similar,
                                           "pairs_above_5pct": 0 if similar else 3,
                                           "pairs": [{}] * 15}}}

    runs = [with_ks(_run(0.87, 0.2, (14, 45), None), False, 0.09),  # crossover: not counted
            with_ks(_run(0.9, 0.43, (14, 45), 38), True, 0.04),
            with_ks(_run(0.9, 0.45, (15, 50), 37), True, 0.06)]
    rows = C.build_claims({"main": {"groups": [], "runs": runs}}, [], None, "quick")
    pdf = next(c for c in rows if c["id"] == "pdf_self_similar")
    assert pdf["agree"] is True and [d["phi"] for d in pdf["ours"]] == [0.9]
    assert pdf["ours"][0]["value"] == pytest.approx(0.05) and pdf["ours"][0]["n"] == 2
    assert "φ = 0.87: 0 of 1 self-similar" in pdf["note"]
    runs[2] = with_ks(runs[2], False, 0.12)  # a run in the scaling state that drifts
    rows = C.build_claims({"main": {"groups": [], "runs": runs}}, [], None, "quick")
    assert next(c for c in rows if c["id"] == "pdf_self_similar")["agree"] is False


def test_coordination_figure_leaves_a_gap_where_every_bubble_is_a_rattler():
    import numpy as np

    t = np.array([0.0, 1.0, 2.0, 3.0])
    run = {"phi": 0.86, "seed": 1, "dim": 2, "sweep": "main", "method": "pc2", "n0": 100,
           "gstar": [], "pdfs": [],
           "series": {"t_star": t, "z": np.array([4.4, 4.1, 0.0, 3.6]),
                      "rattler_fraction": np.array([0.1, 0.2, 1.0, 0.4])}}
    spec = next(f for f in figures.figure_specs([run], {}) if f["name"] == "coordination")
    assert spec["traces"][0]["y"] == [4.1, None, 3.6]  # t* > 0 rows; the z = 0 row is a gap
    assert "Gaps" in spec["caption"]


def test_claim_agreement_rule():
    assert C.within(0.46, 0.01, 0.45, 0.05) is True
    assert C.within(0.60, 0.01, 0.45, 0.05) is False
    assert C.within(0.60, 0.08, 0.45, 0.05) is True   # 2σ covers it
    assert C.within(0.60, 0.2, 0.45, 0.05) is None    # 2σ > 4 tol: cannot decide
    assert C.within(None, None, 0.45, 0.05) is None
    an = {"groups": [{"key": 0.9, "n_runs": 3, "alpha": {"value": 0.30, "stderr": 0.01, "n": 3},
                      "alpha_A": {"value": 0.3, "stderr": 0.01},
                      "alpha_N": {"value": 0.3, "stderr": 0.01},
                      "z": {"runs_below": 0}}],
          "runs": [_run(0.9, a, (10, 40), 30) for a in (0.29, 0.30, 0.31)]}
    rows = C.build_claims({"main": an}, [], None, "quick")
    near = next(c for c in rows if c["id"] == "alpha_near_jamming")
    assert near["agree"] is False and near["ours"][0]["value"] == pytest.approx(0.30)
    assert next(c for c in rows if c["id"] == "N_scaling")["agree"] is True
    jam = C.jamming_claims({"claims": [{"id": "phi_J_2d", "claim": "φ_J ≈ 0.84 in 2D",
                                         "paper": 0.84, "ours": {"value": 0.841},
                                         "agree": True, "criterion": "±0.01"}]})
    assert jam[0]["id"] == "jamming.phi_J_2d" and jam[0]["agree"] is True
    assert C.jamming_claims(None)[0]["agree"] is None


def test_figures_redraw_from_data_files_with_png(tmp_path):
    if figures.chromium() is None:
        pytest.skip("no Chromium: PNG is optional (the HTML figures are tested above)")
    spec = {"name": "radius", "title": "t", "caption": "", "x": {"title": "t*", "log": True},
            "y": {"title": "R", "log": True},
            "traces": [{"name": "a", "x": [1, 10], "y": [1, 3], "mode": "lines"}]}
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "radius.json").write_text(json.dumps(spec))
    assert figures.main([str(tmp_path / "data"), "--out", str(tmp_path / "f"),
                         "--png-prefix", "reproduce-"]) == 0
    png = tmp_path / "f" / "reproduce-radius.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    assert figures.main([str(tmp_path / "empty"), "--out", str(tmp_path / "g")]) == 2


def test_png_inside_a_running_event_loop(tmp_path):
    """A notebook or a server calls the figures from a thread with a running asyncio loop,
    where Playwright's sync API refuses to start: the PNGs must still be drawn."""
    if figures.chromium() is None:
        pytest.skip("no Chromium: PNG is optional (the HTML figures are tested above)")
    spec = {"name": "radius", "title": "t", "caption": "", "x": {"title": "t*", "log": True},
            "y": {"title": "R", "log": True},
            "traces": [{"name": "a", "x": [1, 10], "y": [1, 3], "mode": "lines"}]}

    async def draw():
        return figures.render([spec], tmp_path / "f")

    # a thread of its own, so the loop it runs is the only one there (the test session's
    # browser fixtures may keep one running in the main thread)
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        result = pool.submit(asyncio.run, draw()).result()
    assert "png_note" not in result or not result["png_note"], result
    assert (tmp_path / "f" / "radius.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_jamming_claims_from_the_jamming_summary():
    jam = {"dims": {"2": {"phi_j": {"pressure": {"value": 0.842, "stderr": 0.002, "n_seeds": 3},
                                    "z": {"value": 0.80, "stderr": 0.001}},
                          "exponents": {"pressure": {"value": 1.05, "stderr": 0.02},
                                        "z_excess": {"value": 0.9, "stderr": 0.05},
                                        "g0": {"value": None, "stderr": None,
                                               "reason": "no trusted G0"}},
                          "literature": {"phi_j": 0.84, "pressure": 1.0, "z_excess": 0.5,
                                         "g0": 0.5}}}}
    rows = {c["id"]: c for c in C.jamming_claims(jam)}
    assert rows["jamming.phi_j_2d_pressure"]["agree"] is True
    assert rows["jamming.phi_j_2d_z"]["agree"] is False
    assert rows["jamming.pressure_2d"]["agree"] is True
    assert rows["jamming.z_excess_2d"]["agree"] is False
    assert rows["jamming.g0_2d"]["agree"] is None
    assert rows["jamming.g0_2d"]["note"] == "no trusted G0"


def test_on_a_dask_cluster_the_points_are_bit_identical_to_local_ones(tiny, tmp_path):
    from distributed import LocalCluster

    out, _ = tiny
    with LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                      dashboard_address=":0") as cluster:
        rc = main(["reproduce", "--tiny", "--out", str(tmp_path / "dask"), "--scheduler",
                   cluster.scheduler_address, "--no-png", "--quiet"])
    assert rc == 0
    local = sorted((out / "sweeps" / "main" / "points").iterdir())
    remote = sorted((tmp_path / "dask" / "sweeps" / "main" / "points").iterdir())
    assert [p.name for p in local] == [p.name for p in remote]
    for a, b in zip(local, remote, strict=True):
        assert (a / "series.csv").read_bytes() == (b / "series.csv").read_bytes(), a.name
    s = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert s["parameters"]["scheduler"] == cluster.scheduler_address


def test_quasistatic_comparison_sets_the_two_integrators_side_by_side():
    import numpy as np

    from foamlab.studies.reproduce.results import quasistatic_comparison

    def group(alpha):
        return {"key": 0.88, "alpha": {"value": alpha, "stderr": 0.01},
                "tau_c": {"N_half": {"value": 5.0}},
                "z": {"z_min": {"value": 4.1}, "first_below": {"value": None}}}

    an = {"quasistatic.pc2": {"groups": [group(0.40)]},
          "quasistatic.quasistatic": {"groups": [group(0.42)]}}
    runs = [{"sweep": "quasistatic", "phi": 0.88, "method": m,
             "series": {"t_star": np.array([0.0, 20.0]), "mean_R_over_R_in": np.array([1, v]),
                        "N": np.array([300.0, 100.0])}}
            for m, v in (("pc2", 1.5), ("quasistatic", 1.2))]
    row = quasistatic_comparison(an, runs)["rows"][0]
    assert row["explicit"]["alpha"] == 0.40 and row["quasistatic"]["alpha"] == 0.42
    assert row["R_end_ratio"] == pytest.approx(1.25)
    assert quasistatic_comparison({}, [])["value"] is None
