"""G* spectra that are not to be trusted look it (docs/model.md §4, docs/dashboard.md): a
spectrum whose relaxation did not converge is drawn grey and dotted with its reason on hover,
an unjammed one is marked "unjammed (G = 0)" — on the live view of a real run."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import shot, tiny_scene
from .test_dashboard import LIVE, open_dashboard, set_scene_json, wait_status

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

TRACES = """Array.from(document.getElementById('plot-gstar').data || []).map(t => ({
    name: t.name, color: t.line.color, dash: t.line.dash, meta: t.meta || null,
    hover: t.hovertemplate, points: (t.y || []).filter(v => v !== null).length}))"""


def run_scene(page, lab, scene):
    open_dashboard(page, lab)
    set_scene_json(page, scene, close=True)
    page.click("#run-btn")
    page.wait_for_function(f"{LIVE}.jobId !== ''")
    wait_status(page, "completed")
    jid = page.evaluate(f"{LIVE}.jobId")
    spectra = lab.api("GET", f"/api/jobs/{jid}/gstar").json()
    page.wait_for_function(f"Number({LIVE}.gstarCount) === {len(spectra)}")
    page.wait_for_timeout(300)
    return spectra


def test_unconverged_spectrum_is_grey_dotted_with_its_reason(page, lab):
    scene = tiny_scene(name="unrelaxed G*")
    scene["probes"]["gstar"]["relax"] = False  # linearised about a state with forces
    spectra = run_scene(page, lab, scene)
    assert spectra and all(s["converged"] is False and s["tau_r"] is None for s in spectra)
    assert all("largest force" in s["reason"] for s in spectra)
    assert page.evaluate(f"{LIVE}.gstarUntrusted") == str(len(spectra))
    traces = page.evaluate(TRACES)
    assert len(traces) == 2 * len(spectra)
    for t in traces:
        assert t["meta"]["trusted"] is False and t["color"] == "#9a9a9a"
        assert t["dash"] in ("dot", "dashdot") and "largest force" in t["hover"]
    assert "not converged" in traces[0]["name"]
    # hovering a point shows the reason
    page.evaluate("Plotly.Fx.hover('plot-gstar', [{curveNumber: 0, pointNumber: 3}])")
    page.wait_for_timeout(200)
    assert "largest force" in page.evaluate(
        "document.querySelector('#plot-gstar .hoverlayer').textContent")
    page.locator("#plot-gstar").scroll_into_view_if_needed()
    shot(page, "gstar-unconverged")
    assert page.console.errors == []


def test_unjammed_spectrum_is_marked(page, lab):
    rng = np.random.default_rng(0)
    n, side = 60, 0.4
    rad = rng.normal(0.02, 0.003, n)
    pos = rng.uniform(0, side, (n, 2))
    scene = tiny_scene(name="unjammed G*")  # the builder's fields, then a loose given state
    phi = float(np.pi * np.sum(rad**2) / side**2)
    scene.update(n=n, phi=round(phi, 6), stages=[],
                 initial={"box": [side, side], "positions": pos.tolist(),
                          "radii": rad.tolist()})
    scene["probes"]["gstar"].update(at_t_star=[0], omega={"min": 1e-3, "max": 1, "points": 8})
    scene["output"] = {"snapshots": 1}
    (s,) = run_scene(page, lab, scene)
    assert s["unjammed"] is True and s["converged"] is True and s["tau_r"] is None
    assert max(abs(v) for v in s["g_prime"]) == 0.0
    assert page.evaluate(f"{LIVE}.gstarUnjammed") == "1"
    traces = page.evaluate(TRACES)
    assert "unjammed (G = 0)" in traces[0]["name"] and traces[0]["meta"]["unjammed"] is True
    notes = page.evaluate("(document.getElementById('plot-gstar').layout.annotations || [])"
                          ".map(a => a.text).join(' ')")
    assert "unjammed, G = 0" in notes
    assert page.console.errors == []
