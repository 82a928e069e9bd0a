"""foamlab.analysis: the fits on synthetic series built with known answers, and α on the
committed run folder checked against a least-squares fit done here on the same window."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from foamlab.analysis import (
    RunData,
    RunFolderError,
    analyse_folder,
    analyse_run,
    analyse_runs,
    fits,
    load_run,
    scene_value,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "analysis_run"

ALPHA = 0.45
TAU_IND = 3.0


def synthetic(alpha=ALPHA, tau=TAU_IND, t_end=100.0, dt=0.1, noise=0.0, seed=0, n0=3000,
              phi=0.9, dim=2, z=None, gstar=None) -> RunData:
    """⟨R⟩/R_in = 1 up to the induction time tau, (t*/tau)^alpha after it; N = N0 (R/R_in)^-D,
    ⟨A⟩ ∝ ⟨R⟩ (volume conservation), with optional multiplicative noise."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, t_end + dt / 2, dt), 10)
    r = np.where(t < tau, 1.0, (np.maximum(t, tau) / tau) ** alpha)
    if noise:
        r = r * np.exp(noise * rng.standard_normal(t.size))
        r[0] = 1.0
    n = n0 * r ** (-dim)
    series = {"t": t * 100, "t_star": t, "N": n, "mean_R": 0.006 * r, "mean_R_over_R_in": r,
              "mean_A": 0.004 * r ** (dim - 1), "z": np.full(t.size, 4.5) if z is None else z}
    return RunData(path=None, scene={"name": "synthetic", "dim": dim, "phi": phi, "seed": seed,
                                     "physics": {"epsilon": 0.01}},
                   series=series, summary={"ok": True, "stop_reason": "completed"},
                   gstar=gstar or [])


# -- α and its window ----------------------------------------------------------------------
def test_exact_power_law_after_induction_gives_alpha_and_a_window_after_it():
    a = analyse_run(synthetic())
    al = a["alpha"]
    assert al["reason"] is None
    assert al["window"][0] > TAU_IND  # the window starts after the induction period
    assert al["value"] == pytest.approx(ALPHA, abs=1e-9)
    assert al["stderr"] < 1e-3  # only the window variants that reach into the induction
    # consistency: ⟨A⟩ ∝ t^α (D = 2) and N ∝ t^(-Dα) on the same window
    c = a["consistency"]
    assert c["alpha_A"]["value"] == pytest.approx(ALPHA, abs=1e-9)
    assert c["alpha_N"]["value"] == pytest.approx(ALPHA, abs=1e-9)
    assert c["alpha_N"]["slope_N"] == pytest.approx(-2 * ALPHA, abs=1e-9)
    assert c["ratio_A"]["value"] == pytest.approx(1.0) and c["ratio_N"]["value"] == \
        pytest.approx(1.0)


def test_noisy_power_law_recovers_alpha_within_its_error():
    a = analyse_run(synthetic(noise=0.01, seed=4))
    al = a["alpha"]
    assert al["window"][0] > TAU_IND
    assert al["stderr"] > 0
    assert abs(al["value"] - ALPHA) < 3 * al["stderr"]
    assert al["stderr_window"] >= 0 and al["n_variants"] == 9


def test_wrong_alpha_is_not_reported_as_045():
    al = analyse_run(synthetic(alpha=0.3))["alpha"]
    assert al["value"] == pytest.approx(0.3, abs=1e-9)


def test_no_scaling_state_gives_null_with_a_reason():
    a = analyse_run(synthetic(tau=200.0))  # never leaves the induction plateau
    assert a["alpha"]["value"] is None and "scaling state" in a["alpha"]["reason"]
    assert a["consistency"]["reason"]
    assert a["tau_c"]["R2"]["value"] is None and "never reaches 2" in a["tau_c"]["R2"]["reason"]


def test_window_ends_before_n_floor():
    a = analyse_run(synthetic(n0=3000), n_floor=300)
    t_floor = TAU_IND * 10.0 ** (math.log10(3000 / 300) / (2 * ALPHA))  # N = 300 there
    assert a["alpha"]["window"][1] <= t_floor
    assert a["alpha"]["range"][1] <= t_floor


def test_foam_below_n_floor_from_the_start_gives_a_reason():
    a = analyse_run(synthetic(n0=30))
    assert a["alpha"]["value"] is None and "n_floor" in a["alpha"]["reason"]
    assert analyse_run(synthetic(n0=30), n_floor=1)["alpha"]["value"] == \
        pytest.approx(ALPHA, abs=1e-9)


def test_unknown_option_is_refused():
    with pytest.raises(ValueError, match="unknown analysis option"):
        analyse_run(synthetic(), bandwidth=3)


# -- τc --------------------------------------------------------------------------------------
def test_known_tau_c_from_both_criteria():
    tc = analyse_run(synthetic())["tau_c"]
    # ⟨R⟩/R_in = 2 at tau 2^(1/α); N = N0/2 at tau 2^(1/(Dα)) (exact: log interpolation)
    assert tc["R2"]["value"] == pytest.approx(TAU_IND * 2 ** (1 / ALPHA), rel=1e-9)
    assert tc["N_half"]["value"] == pytest.approx(TAU_IND * 2 ** (1 / (2 * ALPHA)), rel=1e-9)


def test_crossing_time_interpolates_in_log():
    t = [1.0, 10.0]
    y = [1.0, 4.0]  # y = t^(log10 4): y = 2 at t = 10^0.5
    assert fits.crossing_time(t, y, 2.0, rising=True) == pytest.approx(10 ** 0.5)
    assert fits.crossing_time(t, y, 5.0, rising=True) is None


# -- z ---------------------------------------------------------------------------------------
def test_z_crossing_first_below_and_return():
    t = np.round(np.arange(0.0, 100.05, 0.1), 10)
    z = np.where((t > 20) & (t < 40), 3.9, 4.2)
    a = analyse_run(synthetic(z=z))["z"]
    assert a["z_c"] == 4.0
    assert a["first_below"] == pytest.approx(20.1)
    assert a["returns_above"] is True and a["ends_below"] is False
    assert a["crossings"] == 2
    z2 = np.where(t > 50, 3.95, 4.2)
    b = analyse_run(synthetic(z=z2))["z"]
    assert b["first_below"] == pytest.approx(50.1) and b["returns_above"] is False
    c = analyse_run(synthetic(z=np.full(t.size, 6.3), dim=3))["z"]
    assert c["z_c"] == 6.0 and c["first_below"] is None


# -- τr and the G* exclusions --------------------------------------------------------------
def _rec(t_star, tau_r, **flags):
    return {"t_star": t_star, "tau_r": tau_r, "converged": True, "unjammed": False,
            "shear_stable": True, "g0": 1.0, "g_aff": 2.0, **flags}


def test_excluded_spectra_are_counted_not_used():
    recs = [_rec(1, 10.0), _rec(3, 10 * 3 ** ALPHA), _rec(10, 10 * 10 ** ALPHA),
            _rec(30, 10 * 30 ** ALPHA),
            _rec(2, 999.0, converged=False), _rec(4, None, unjammed=True),
            _rec(5, 999.0, shear_stable=False), _rec(6, None)]
    tr = analyse_run(synthetic(gstar=recs))["tau_r"]
    ex = tr["excluded"]
    assert ex == {"total": 8, "not_converged": 1, "unjammed": 1, "shear_unstable": 1,
                  "no_crossing": 1, "used": 4}
    assert [r["t_star"] for r in tr["records"]] == [1, 3, 10, 30]
    assert tr["records"][0]["tau_r_t_star"] == pytest.approx(0.1)  # ε = 0.01
    assert tr["age_exponent"]["value"] == pytest.approx(ALPHA, abs=1e-9)


# -- across φ: φc, β, seeds, the collapse -----------------------------------------------------
PHI_C, BETA = 0.873, 0.45


def test_divergence_fit_recovers_phi_c_and_beta():
    phi = np.array([0.876, 0.88, 0.89, 0.90, 0.92, 0.95])
    rng = np.random.default_rng(1)
    tau = 2.0 * (phi - PHI_C) ** (-BETA) * np.exp(0.01 * rng.standard_normal(phi.size))
    f = fits.fit_divergence(phi, tau, 0.01 * tau)
    assert f["reason"] is None
    pc, b = f["phi_c"], f["beta"]
    assert abs(pc["value"] - PHI_C) < max(3 * pc["stderr"], 1e-4)
    assert abs(b["value"] - BETA) < max(3 * b["stderr"], 1e-3)
    assert pc["stderr"] < 0.003 and b["stderr"] < 0.1
    exact = fits.fit_divergence(phi, 2.0 * (phi - PHI_C) ** (-BETA))
    assert exact["phi_c"]["value"] == pytest.approx(PHI_C, abs=1e-6)
    assert exact["beta"]["value"] == pytest.approx(BETA, abs=1e-5)


def test_divergence_fit_needs_four_groups():
    f = fits.fit_divergence([0.88, 0.9, 0.95], [5.0, 3.0, 2.0])
    assert f["phi_c"]["value"] is None and "at least 4" in f["reason"]


def test_analyse_runs_combines_seeds_and_fits_phi_c():
    runs = []
    phis = [0.876, 0.88, 0.89, 0.90, 0.95]
    for phi in phis:
        for seed in (1, 2, 3):
            tau = 0.5 * (phi - PHI_C) ** (-BETA) * (1 + 0.01 * (seed - 2))
            runs.append(synthetic(tau=tau, phi=phi, seed=seed, t_end=200.0, dt=0.2))
    a = analyse_runs(runs, by="phi")
    assert [g["key"] for g in a["groups"]] == phis
    g = a["groups"][0]
    assert g["n_runs"] == 3 and g["seeds"] == [1, 2, 3]
    assert g["differs_in"] == []  # only the seeds differ within a group
    taus = [r["tau_c"]["R2"]["value"] for r in a["runs"][:3]]
    assert g["tau_c"]["R2"]["value"] == pytest.approx(np.mean(taus))
    assert g["tau_c"]["R2"]["stderr"] == pytest.approx(np.std(taus, ddof=1) / math.sqrt(3))
    assert g["alpha"]["value"] == pytest.approx(ALPHA, abs=1e-6)
    div = a["across"]["tau_c_divergence"]["R2"]
    assert div["phi_c"]["value"] == pytest.approx(PHI_C, abs=5e-4)
    assert div["beta"]["value"] == pytest.approx(BETA, abs=0.02)
    assert div["bootstrap"]["n"] > 100 and div["bootstrap"]["phi_c_stderr"] is not None
    # the N = N0/2 criterion: τc ∝ the same divergence (tau 2^(1/(Dα)))
    assert a["across"]["tau_c_divergence"]["N_half"]["phi_c"]["value"] == \
        pytest.approx(PHI_C, abs=5e-4)


def test_groups_say_what_else_differs():
    runs = [synthetic(seed=1), synthetic(seed=2)]
    runs[1].scene["physics"]["epsilon"] = 0.02
    g = analyse_runs(runs)["groups"][0]
    assert g["differs_in"] == ["physics.epsilon"]


def test_a_field_added_since_a_run_was_written_is_not_a_difference():
    import copy

    from foamlab.analysis.runs import differs_in
    from foamlab.scene import load_scene
    from foamlab.scene.presets import paper_scene

    new = load_scene(paper_scene(0.9, n=100)).model_dump(mode="json")
    old = copy.deepcopy(new)
    del old["integrator"]["quasistatic"]  # as stored before those fields existed
    assert differs_in([old, new], ("seed",)) == []
    old["physics"]["epsilon"] = 0.01
    assert differs_in([old, new], ("seed",)) == ["physics.epsilon"]


def test_collapse_exponent_recovers_a():
    a0 = 0.55
    groups = []
    for phi in (0.88, 0.89, 0.90, 0.95):
        dphi = phi - PHI_C
        tc = dphi ** (-a0)
        t = np.geomspace(0.3, 300, 8)
        x = t / tc
        tau = tc * x / (1 + x) ** 0.55  # T(x): slope 1 at small x, 0.45 at large x
        groups.append((dphi, t, tau))
    col = fits.collapse_exponent(groups)
    assert col["reason"] is None
    assert abs(col["value"] - a0) < 0.03
    assert col["stderr"] is not None and col["stderr"] > 0


def test_collapse_costs_at_once_equal_one_at_a_time():
    rng = np.random.default_rng(3)
    groups = [(d, np.exp(rng.uniform(0, 4, 15)), np.exp(rng.normal(0, 1, 15)))
              for d in (0.005, 0.02, 0.08)]
    grid = np.arange(0, 2.0001, 0.05)
    one = np.array([fits.collapse_cost(a, groups) for a in grid])
    np.testing.assert_allclose(fits.collapse_costs(grid, groups), one, rtol=1e-10)


def _collapse_runs(a0=0.55, induction=None, seeds=(1, 2, 3), noise=0.0):
    """Run analyses (only what the collapse reads) whose trusted τr follow the master curve
    τr = τc 𝒯(t*/τc), τc = Δφ^(−a0); with ``induction``, τr is instead a constant 0.02
    (independent of φ) at ages before the run's α window, which starts at ``induction``."""
    rng = np.random.default_rng(7)
    keyed = []
    for phi in (0.88, 0.89, 0.90, 0.95):
        tc = (phi - PHI_C) ** (-a0)
        runs = []
        for _ in seeds:
            t = np.geomspace(0.5, 300, 10)
            x = t / tc
            tau = tc * x / (1 + x) ** 0.55 * np.exp(noise * rng.normal(size=t.size))
            if induction is not None:
                tau = np.where(t < induction, 0.02, tau)
            recs = [{"t_star": float(a), "tau_r": float(b), "tau_r_t_star": float(b)}
                    for a, b in zip(t, tau, strict=True)]
            runs.append({"phi": phi, "alpha": {"window": [induction or 0.5, 300.0]},
                         "tau_r": {"records": recs}})
        keyed.append((phi, runs))
    return keyed


def test_tau_r_collapse_of_runs_with_a_bootstrap_over_runs():
    from foamlab.analysis.runs import tau_r_collapse

    col = tau_r_collapse(_collapse_runs(noise=0.1), PHI_C, n_boot=60)
    assert abs(col["value"] - 0.55) < 0.1 and col["phi_c"] == PHI_C
    boot = col["bootstrap"]
    assert boot["n"] >= 30 and boot["stderr"] > 0
    assert boot["ci95"][0] <= col["value"] <= boot["ci95"][1]
    # the same records of one run at every φ (no scatter between runs): the bootstrap cannot
    # move a, unlike the fit's error, which reads the ages as independent
    exact = tau_r_collapse(_collapse_runs(seeds=(1,)), PHI_C, n_boot=20)
    assert exact["bootstrap"]["stderr"] == pytest.approx(0.0, abs=1e-12)


def test_tau_r_collapse_after_the_induction_period():
    from foamlab.analysis.runs import tau_r_collapse

    keyed = _collapse_runs(induction=10.0)
    every = tau_r_collapse(keyed, PHI_C, n_boot=0)
    late = tau_r_collapse(keyed, PHI_C, after_induction=True, n_boot=0)
    # a τr independent of φ before the window pulls the all-ages exponent down; the records
    # from each run's window start recover the master curve's a
    assert every["value"] < 0.45
    assert abs(late["value"] - 0.55) < 0.03
    assert late["n_points"] < every["n_points"] and late["records"].startswith("after")
    no_window = [(phi, [{**r, "alpha": {"window": None}} for r in runs]) for phi, runs in keyed]
    assert tau_r_collapse(no_window, PHI_C, after_induction=True)["value"] is None


def test_collapse_needs_two_groups():
    col = fits.collapse_exponent([(0.01, [1, 2, 3, 4, 5], [1, 2, 3, 4, 5])])
    assert col["value"] is None and "2 groups" in col["reason"]


def test_scene_value_dotted():
    s = {"phi": 0.9, "physics": {"epsilon": 0.01}, "stages": [{}, {"until": {"t_star": 5}}]}
    assert scene_value(s, "physics.epsilon") == 0.01
    assert scene_value(s, "stages[1].until.t_star") == 5
    assert scene_value(s, "nope.x") is None


# -- the committed run folder ----------------------------------------------------------------
def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {c: np.array([float(r[c]) for r in rows]) for c in rows[0]}


def test_committed_run_alpha_matches_an_independent_fit():
    a = analyse_folder(DATA)
    assert a["kind"] == "run" and a["dim"] == 2
    s0 = _csv_columns(DATA / "series.csv")["N"]
    assert (a["n_initial"], a["n_final"]) == (int(s0[0]), int(s0[-1]))  # counts, as integers
    assert isinstance(a["n_initial"], int) and isinstance(a["n_final"], int)
    al = a["alpha"]
    assert al["reason"] is None
    t0, t1 = al["window"]
    s = _csv_columns(DATA / "series.csv")
    sel = (s["t_star"] >= t0) & (s["t_star"] <= t1)
    slope = np.polyfit(np.log(s["t_star"][sel]), np.log(s["mean_R_over_R_in"][sel]), 1)[0]
    assert al["value"] == pytest.approx(slope, abs=1e-10)
    assert al["n_points"] == int(sel.sum())
    # a coarsening foam at φ = 0.9: between the bubbly (1/3) and dry (1/2) limits
    assert 0.3 < al["value"] < 0.55
    assert al["stderr"] < 0.05
    # the window lies after the induction period, where the local slope has risen
    assert t0 > 1.0
    # N ∝ t^(-2α'') on the same window, independently
    nslope = np.polyfit(np.log(s["t_star"][sel]), np.log(s["N"][sel]), 1)[0]
    assert a["consistency"]["alpha_N"]["value"] == pytest.approx(-nslope / 2, abs=1e-10)
    # τc from ⟨R⟩/R_in = 2: between the two rows around the first crossing
    tc = a["tau_c"]["R2"]["value"]
    k = int(np.argmax(s["mean_R_over_R_in"] >= 2))
    assert s["t_star"][k - 1] <= tc <= s["t_star"][k]
    # z: the run stays jammed (φ = 0.9)
    coars = s["t_star"] > 0
    assert a["z"]["z_min"] <= s["z"][coars].min() + 1e-12
    assert a["z"]["first_below"] is None
    # G*: every spectrum is counted, used or excluded
    spectra = json.loads((DATA / "gstar.json").read_text())
    ex = a["tau_r"]["excluded"]
    assert ex["total"] == len(spectra)
    assert ex["used"] + ex["not_converged"] + ex["unjammed"] + ex["shear_unstable"] + \
        ex["no_crossing"] == len(spectra)
    # the PDF statistic on the snapshots in the window
    ks = a["radius_pdf"]["ks"]
    assert ks["n_ages"] >= 2 and 0 <= ks["value"] <= 1
    # in the scaling state the PDF of R/<R> does not change: the pairs pass together at 5 %
    assert ks["self_similar"] is True
    assert ks["p_family"] == pytest.approx(0.05 / len(ks["pairs"]))
    assert all(p["p"] >= ks["p_family"] and p["D"] < p["D_crit_family"] for p in ks["pairs"])
    assert all(p["D_crit_family"] > p["D_crit"] for p in ks["pairs"]) or len(ks["pairs"]) == 1


def test_ks_tells_a_changing_pdf_from_a_steady_one():
    rng = np.random.default_rng(2)
    run = synthetic()
    ts = [10.0, 20.0, 40.0]
    run.snapshots = [{"t": 0.0, "t_star": t, "radii": rng.gamma(4.0, 1.0, 2000) * t}
                     for t in ts]
    steady = analyse_run(run)["radius_pdf"]["ks"]
    assert steady["self_similar"] is True and steady["n_ages"] == 3
    run.snapshots = [{"t": 0.0, "t_star": t, "radii": rng.gamma(k, 1.0, 2000)}
                     for t, k in zip(ts, (8.0, 4.0, 2.0), strict=True)]  # broadening
    broad = analyse_run(run)["radius_pdf"]["ks"]
    assert broad["self_similar"] is False and broad["value"] > 0.1
    assert broad["pairs_above_5pct"] == 3


def test_ks_verdict_holds_its_level_over_many_steady_runs():
    """Steady PDFs (the same distribution at every age) are called self-similar in ≥ 95 % of
    runs: the family of a run's 15 pairs is tested at 5 %, not each pair (which would fail
    ~ a third of such runs by chance)."""
    from foamlab.analysis.run import ks_crit

    assert ks_crit(0.05) == pytest.approx(1.358, abs=1e-3)
    rng = np.random.default_rng(7)
    run = synthetic()
    ts = [10.0, 15.0, 20.0, 25.0, 30.0, 35.0]
    verdicts, uncorrected = [], []
    for _ in range(60):
        run.snapshots = [{"t": 0.0, "t_star": t, "radii": rng.gamma(4.0, 1.0, 800)} for t in ts]
        ks = analyse_run(run)["radius_pdf"]["ks"]
        assert len(ks["pairs"]) == 15
        verdicts.append(ks["self_similar"])
        uncorrected.append(ks["pairs_above_5pct"] == 0)
    assert sum(verdicts) >= 54  # ≥ 90 % of 60 (the level is 95 %; margin for 60 draws)
    assert sum(uncorrected) < sum(verdicts)  # the per-pair rule fails steady runs more often


def test_load_run_reads_every_file():
    run = load_run(DATA)
    assert run.series["t_star"].size > 100
    assert run.scene["n"] == 800 and run.summary["stop_reason"] == "completed"
    assert len(run.snapshots) == 8 and run.snapshots[0]["radii"].size == 800
    assert run.radius_pdf and "density" in run.radius_pdf[0]
    assert run.gstar and "tau_r" in run.gstar[0]


def test_analyse_folder_sweep_and_neither(tmp_path):
    with pytest.raises(RunFolderError, match="neither a run folder"):
        analyse_folder(tmp_path)
    with pytest.raises(RunFolderError, match="not a folder"):
        analyse_folder(tmp_path / "missing")
    (tmp_path / "sweep.json").write_text(json.dumps({"grid": {"phi": [0.9], "seed": [3, 4]}}))
    with pytest.raises(RunFolderError, match="no point folder"):
        analyse_folder(tmp_path)
    for i, seed in enumerate((3, 4)):
        shutil.copytree(DATA, tmp_path / "points" / f"{i:03d}-phi=0.9_seed={seed}")
    a = analyse_folder(tmp_path)
    assert a["kind"] == "sweep" and a["by"] == "phi" and a["n_runs"] == 2
    g = a["groups"][0]
    assert g["key"] == 0.9 and g["alpha"]["n"] == 2
    assert g["alpha"]["stderr"] == 0.0  # the same run twice
    assert a["across"]["tau_c_divergence"]["R2"]["phi_c"]["value"] is None


def test_empty_and_short_runs_give_reasons_not_errors():
    empty = RunData(path=None, scene={"dim": 2}, series={})
    a = analyse_run(empty)
    assert a["alpha"]["value"] is None and a["alpha"]["reason"]
    assert a["tau_c"]["R2"]["value"] is None and a["z"]["reason"]
    json.dumps(a)  # JSON-able
    short = synthetic(t_end=0.3)
    b = analyse_run(short)
    assert b["alpha"]["value"] is None and "fewer than 5" in b["alpha"]["reason"]
