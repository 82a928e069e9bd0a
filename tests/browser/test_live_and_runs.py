"""The live view and the runs list as a user sees them: layout at 1600x1000, snapshots that
follow the run (and a slider to look back), the time left, the header's counts, Open, the
differing-fields column and the info icon (see conftest.py)."""

from __future__ import annotations

import time

import pytest

from .conftest import long_scene, shot, tiny_scene
from .test_dashboard import open_dashboard, set_scene_json

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

LIVE = "document.getElementById('live').dataset"
# elements that scroll on their own (form controls such as the scene JSON textarea aside)
SCROLLERS = """[...document.querySelectorAll('body *')].filter(e => {
    if (['TEXTAREA', 'SELECT'].includes(e.tagName)) return false;
    const c = getComputedStyle(e);
    return (/(auto|scroll)/.test(c.overflowY) && e.scrollHeight > e.clientHeight + 1)
        || (/(auto|scroll)/.test(c.overflowX) && e.scrollWidth > e.clientWidth + 1);
  }).map(e => e.tagName + '#' + e.id + '.' + e.className)"""


def in_view(page, selector: str) -> bool:
    """The element lies inside the window and is what the window shows at its centre."""
    return page.evaluate("""(sel) => {
        const e = document.querySelector(sel), r = e.getBoundingClientRect();
        const hit = document.elementFromPoint((r.left + r.right) / 2, (r.top + r.bottom) / 2);
        return r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth
               && r.height > 0 && (hit === e || e.contains(hit));
    }""", selector)


def header_shows(page, running: int, timeout_ms: int = 10_000) -> None:
    page.wait_for_function("(t) => document.getElementById('health').textContent.includes(t)",
                           arg=f"{running} running", timeout=timeout_ms)


def test_1600x1000_has_one_scroll_area_and_the_run_button_in_view(page, lab):
    page.set_viewport_size({"width": 1600, "height": 1000})
    open_dashboard(page, lab)
    page.wait_for_timeout(300)
    assert page.evaluate("scrollY") == 0  # the page opens at its top
    assert page.evaluate(SCROLLERS) == []
    assert page.evaluate("document.scrollingElement.scrollHeight > innerHeight")
    assert in_view(page, "#run-btn")
    shot(page, "layout-1600x1000")
    # scrolled through the builder, the button stays in view (it sticks to the window)
    page.evaluate("window.scrollTo(0, 600)")
    page.wait_for_timeout(100)
    assert in_view(page, "#run-btn")
    assert page.evaluate(SCROLLERS) == []
    shot(page, "layout-1600x1000-scrolled")
    assert page.console.errors == []


def test_time_left_from_the_quantity_that_ends_the_stage(page, lab):
    """eta.js on progress frames: steady N^(-1/2·D) or t* rates give the right time; a rising
    rate gives a range around it; before N moves a t* limit is only a bound."""
    open_dashboard(page, lab)
    res = page.evaluate("""async () => {
      const { Eta, etaText } = await import('/js/eta.js');
      const fmt = (s) => s.toFixed(1) + ' s';
      const scene = { dim: 2, stages: [
        { effects: ['elastic', 'compress'] },
        { effects: ['elastic'], until: { relaxed: { rtol: 1e-5, window: 200 } } },
        { effects: ['elastic', 'gas_film'], until: { n_below: 100, t_star: 50 } } ] };
      const out = {};
      // a 19 s run: 6 s of preparation (two thirds of the progress), then 1/N grows steadily
      // from 1/300 to 1/100 in 13 s; at 69 % (wall 10 s) 9 s are left
      let e = new Eta();
      for (let w = 0; w <= 6; w += 0.5) e.add({ wall_s: w, stage: w < 3 ? 0 : 1,
        progress: w < 3 ? w / 9 : 1 / 3 + (w - 3) / 9, N: 300, t_star: 0, t: w, steps: 10 * w });
      for (let w = 6.5; w <= 10; w += 0.5) {
        const u = 1 / 300 + (1 / 100 - 1 / 300) * (w - 6) / 13;
        e.add({ wall_s: w, stage: 2, progress: 2 / 3 + (w - 6) / 39, N: 1 / u, t_star: w - 6,
                t: w, steps: 10 * w });
      }
      out.steady = e.estimate(scene);
      out.steadyText = etaText(out.steady, 0, fmt);
      // t* ends the stage: 1 t* per s towards 50, N constant -> t* bounds the time left
      e = new Eta();
      for (let w = 0; w <= 5; w += 0.5) e.add({ wall_s: w, stage: 2, progress: 0.7, N: 300,
        t_star: w, t: w, steps: w });
      out.bound = e.estimate(scene);
      out.boundText = etaText(out.bound, 0, fmt);
      // only t*: steady, settled
      const tsScene = { dim: 2, stages: [{ effects: ['gas_film'], until: { t_star: 10 } }] };
      e = new Eta();
      for (let w = 0; w <= 4; w += 0.5) e.add({ wall_s: w, stage: 0, progress: w / 10, N: 50,
        t_star: w, t: w, steps: w });
      out.tstar = e.estimate(tsScene);
      // a rate that doubles every 2 s (bubbles vanish, steps get cheaper): t* = 2 (2^(w/2)-1)/ln 2
      e = new Eta();
      const ts = (w) => 2 * (2 ** (w / 2) - 1) / Math.LN2;
      for (let w = 0; w <= 6; w += 0.25) e.add({ wall_s: w, stage: 0, progress: 0, N: 50,
        t_star: ts(w), t: w, steps: w });
      const until = { t_star: ts(10) };
      out.rising = e.estimate({ dim: 2, stages: [{ effects: ['gas_film'], until }] });
      out.risingText = etaText(out.rising, 0, fmt);
      // in the first of three stages: the text says that more follow
      e = new Eta();
      for (let w = 0; w <= 2; w += 0.5) e.add({ wall_s: w, stage: 0, progress: w / 9, N: 300,
        t_star: 0, t: w, steps: w });
      out.firstText = etaText(e.estimate(scene), 0, fmt);
      out.none = new Eta().estimate(scene);
      return out;
    }""")
    st = res["steady"]
    assert st["by"] == "N" and st["settled"], st
    assert st["lo"] == pytest.approx(9.0, rel=0.05) and st["hi"] == pytest.approx(9.0, rel=0.05)
    assert res["steadyText"] == "~9.0 s left"
    b = res["bound"]
    assert b["bound"] and not b["settled"] and b["hi"] == pytest.approx(45.0, rel=0.02), b
    assert res["boundText"].startswith("at most ~45")
    t = res["tstar"]
    assert t["settled"] and t["lo"] == pytest.approx(6.0, rel=0.02), t
    r = res["rising"]  # the truth is 4 s: the range holds it, the changing-rate end finds it
    assert not r["settled"] and r["lo"] == pytest.approx(4.0, rel=0.05) and r["hi"] > 5, r
    assert "–" in res["risingText"]
    assert "then 2 more stages" in res["firstText"]
    assert res["none"] is None


def lab_idle(lab, timeout: float = 90) -> None:
    """No job of an earlier test still queued, running or being stopped."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        h = lab.api("GET", "/api/health").json()
        if h["running"] == 0 and h["queued"] == 0:
            return
        time.sleep(0.3)
    raise AssertionError(f"the lab is still busy: {h}")


def ready_to_follow(page, lab, name: str, width: int, height: int) -> None:
    """An idle lab, the dashboard open on a 900-bubble run named ``name`` (not started), the
    header at "0 running", and every timer of the page so far stopped (the header's 5 s poll
    among them): the header must then follow the run from what the page sees happen."""
    lab_idle(lab)  # the header's count then changes with this run only
    page.set_viewport_size({"width": width, "height": height})
    open_dashboard(page, lab)
    set_scene_json(page, tiny_scene(n=900, n_below=150, name=name), close=True)
    header_shows(page, 0)
    page.evaluate("(() => { const top = setInterval(() => {}, 1e6);"
                  " for (let i = 1; i <= top; i++) clearInterval(i); })()")


def test_live_view_follows_the_run_and_scrubs_back(page, lab):
    ready_to_follow(page, lab, "follow me", 1600, 1000)
    page.click("#run-btn")
    page.wait_for_function(f"{LIVE}.status === 'running'", timeout=60_000)
    # the header counts the run (it used to follow a 5 s poll only)
    header_shows(page, 1)
    assert in_view(page, "#plot-bubbles") and page.evaluate("scrollY") == 0
    # following: each snapshot is shown as it arrives
    page.wait_for_function(f"Number({LIVE}.snapshots) >= 3 && {LIVE}.status === 'running'",
                           timeout=90_000)
    assert page.evaluate(f"{LIVE}.follow") == "1"
    assert "follows the run" in page.inner_text("#snap-label")
    assert page.get_attribute("#snap-follow", "aria-pressed") == "true"
    page.wait_for_function(
        "(() => { const l = window.foamlab.live; const s = l.snapList();"
        " return l.snap && l.snap.index === s[s.length - 1].index; })()", timeout=10_000)
    snap = page.evaluate("(() => { const s = window.foamlab.live.snap;"
                         " return {index: s.index, t_star: s.t_star, t: s.t}; })()")
    assert snap["t_star"] > 0  # snapshots fall in the coarsening, not on the preparation
    # the series plots mark the shown snapshot's time, the PDF shows its distribution last
    page.wait_for_function("""(() => { const s = window.foamlab.live.snap;
        const line = (document.getElementById('plot-N').layout.shapes || [])
          .find(x => x.name === 'snapshot');
        const pdf = document.getElementById('plot-pdf').data || [];
        return line && line.x0 === s.t_star && pdf.length
          && pdf[pdf.length - 1].name === 't* = ' + window.FoamPlots.fmt(s.t_star); })()""",
                           timeout=5_000)
    # the time left, while running
    assert "left" in page.inner_text("#live-progress-text")
    shot(page, "live-following")
    # scrub back to the first snapshot: following stops and says so
    page.evaluate("""(() => { const s = document.getElementById('snap-scrub');
        s.value = '0'; s.dispatchEvent(new Event('input', { bubbles: true })); })()""")
    page.wait_for_function(f"{LIVE}.follow === '0' && {LIVE}.snapshot === '0'")
    assert page.get_attribute("#snap-follow", "aria-pressed") == "false"
    label = page.inner_text("#snap-label")
    assert label.startswith("#0 ") and ("held here" in label or "Show the last" in label)
    n_known = int(page.evaluate(f"{LIVE}.snapshots"))
    shot(page, "live-scrubbed")
    # new snapshots come in, the view stays where the user put it
    page.wait_for_function(f"Number({LIVE}.snapshots) > {n_known} || {LIVE}.status === 'completed'",
                           timeout=90_000)
    page.wait_for_timeout(600)
    assert page.evaluate(f"{LIVE}.snapshot") == "0"
    # Follow again: back to the newest
    page.click("#snap-follow")
    page.wait_for_function(
        "(() => { const l = window.foamlab.live; const s = l.snapList();"
        " return l.follow && l.snap && l.snap.index === s[s.length - 1].index"
        " && l.snap.index > 0; })()", timeout=10_000)
    page.wait_for_function(f"{LIVE}.status === 'completed'", timeout=120_000)
    header_shows(page, 0)
    jid = page.evaluate(f"{LIVE}.jobId")
    stored = lab.api("GET", f"/api/jobs/{jid}/snapshots").json()
    assert len(stored) == 20 and sum(s["t_star"] == 0 for s in stored) == 1
    page.wait_for_function(f"Number({LIVE}.snapshots) === {len(stored)}")
    shot(page, "live-completed")
    assert page.console.errors == []


def test_runs_list_differs_open_and_info_icon(page, lab):
    ids = {}
    for n, phi in ((150, 0.9), (170, 0.9), (150, 0.86)):
        r = lab.api("POST", "/api/jobs", json=tiny_scene(n=n, phi=phi, name="quick-same"))
        assert r.status_code == 201, r.text
        ids[(n, phi)] = r.json()["id"]
    long = lab.api("POST", "/api/jobs", json={**long_scene(), "name": "to cancel"}).json()["id"]
    open_dashboard(page, lab)
    page.click("#tab-runs")
    for jid in ids.values():
        page.wait_for_selector(f'tr[data-job-id="{jid}"][data-status="completed"]',
                               timeout=120_000)
    lab.api("POST", f"/api/jobs/{long}/cancel")
    page.wait_for_selector(f'tr[data-job-id="{long}"][data-status="cancelled"]', timeout=60_000)

    def differs(jid):
        sel = f'tr[data-job-id="{jid}"] td.differs'
        page.wait_for_function("(s) => (document.querySelector(s)?.dataset.differs || '') !== ''",
                               arg=sel)
        return page.get_attribute(sel, "data-differs")

    texts = {k: differs(jid) for k, jid in ids.items()}
    assert "n=150" in texts[(150, 0.9)] and "φ=0.9" in texts[(150, 0.9)], texts
    assert "n=170" in texts[(170, 0.9)]
    assert "φ=0.86" in texts[(150, 0.86)]
    assert len(set(texts.values())) == 3  # the rows tell the runs apart
    assert "name" not in " ".join(texts.values())
    # the note of the cancelled run: an inline SVG icon, no glyph that needs a font
    icon = page.locator(f'tr[data-job-id="{long}"] svg.icon')
    assert icon.count() == 1
    assert icon.get_attribute("aria-label").startswith("cancelled")
    # its size, read in one pass of the page once laid out (the list re-renders as it polls)
    box = page.wait_for_function(
        """(id) => { const e = document.querySelector(`tr[data-job-id="${id}"] svg.icon`);
            const r = e ? e.getBoundingClientRect() : null;
            return r && r.width > 0 ? [r.width, r.height] : null; }""", arg=long).json_value()
    assert box[0] > 5 and box[1] > 5, box
    assert "ⓘ" not in page.inner_text("#jobs-table")
    shot(page, "runs-differs")
    # Open: the live view follows that run and the builder shows its scene
    jid = ids[(170, 0.9)]
    page.click(f'tr[data-job-id="{jid}"] button:text("Open")')
    page.wait_for_function(f"{LIVE}.jobId === '{jid}' && {LIVE}.status === 'completed'")
    page.wait_for_function("document.getElementById('f-n').value === '170'")
    assert page.input_value("#f-name") == "quick-same"
    assert page.input_value("#f-phi") == "0.9"
    assert jid[:8] in page.inner_text("#submit-note")
    assert page.is_visible("#panel-live")
    shot(page, "runs-opened")
    assert page.console.errors == []


# every 40 ms while following: the label's snapshot against the bubble view's title and the
# N plot's marker (they were one or two snapshots apart: the label named the newest one
# announced while the panel still drew the one before)
SAMPLER = """(() => {
  window.__snapSamples = 0; window.__snapMismatch = [];
  window.__sampler = setInterval(() => {
    const l = window.foamlab.live;
    if (!l.follow) return;
    const label = document.getElementById('snap-label').textContent;
    const m = label.match(/^#(\\d+) · t\\* (\\S+) · N (\\d+)/);
    const lay = document.getElementById('plot-bubbles').layout || {};
    const title = (lay.title && lay.title.text) || '';
    const t = title.match(/N = (\\d+) · t\\* = (\\S+) ·/);
    if (!m || !t) return;
    window.__snapSamples++;
    const line = ((document.getElementById('plot-N').layout || {}).shapes || [])
      .find(x => x.name === 'snapshot');
    const marker = line ? window.FoamPlots.fmt(line.x0) : null;
    if (m[3] !== t[1] || m[2] !== t[2] || (marker !== null && marker !== m[2])) {
      window.__snapMismatch.push({ label, title, marker });
    }
  }, 40);
})()"""

# the next /api/health answer is held back 7 s (a poll overtaken by the later requests; 7 s:
# past the last refresh that the run starting asks for, 2.5 s after its status changed)
HOLD_HEALTH = """(() => {
  const orig = window.fetch;
  let hold = true;
  window.fetch = (url, opts) => {
    const p = orig(url, opts);
    if (!hold || !String(url).endsWith('/api/health')) return p;
    hold = false;
    return p.then((r) => new Promise((res) => setTimeout(() => {
      window.__heldHealth = true; res(r); }, 7000)));
  };
  window.foamlab.health();
})()"""


def test_live_label_bubbles_and_marker_show_one_snapshot(page, lab):
    ready_to_follow(page, lab, "one snapshot", 1400, 900)
    # a health answer asked for before the run and delivered after the newer ones must not
    # put "0 running" back in the header
    page.evaluate(HOLD_HEALTH)
    page.evaluate(SAMPLER)
    page.click("#run-btn")
    page.wait_for_function(f"{LIVE}.status === 'running'", timeout=60_000)
    header_shows(page, 1)
    page.wait_for_function("window.__heldHealth === true", timeout=15_000)
    page.wait_for_timeout(300)
    # (on this 2-core host the run lasts well past the held answer; a faster machine may
    # have finished it, and then the header is checked at the end below)
    if page.evaluate(f"{LIVE}.status") == "running":
        assert "1 running" in page.inner_text("#health")
        assert "Running as" in page.inner_text("#submit-note")
    page.wait_for_function(f"Number({LIVE}.snapshots) >= 6 || {LIVE}.status === 'completed'",
                           timeout=90_000)
    marker = page.evaluate("""(document.getElementById('plot-N').layout.annotations || [])
        .map(a => a.text).filter(t => t.startsWith('snapshot'))""")
    if page.evaluate(f"{LIVE}.status") == "running":
        assert marker == ["snapshot (newest)"], marker
    shot(page, "live-one-snapshot")
    page.wait_for_function(f"{LIVE}.status === 'completed'", timeout=120_000)
    page.wait_for_timeout(1000)
    samples, mismatch = page.evaluate("[window.__snapSamples, window.__snapMismatch]")
    assert samples > 50
    assert mismatch == [], mismatch[:5]
    # the run is over: the marker says the last snapshot, not the newest; the note beside
    # Run no longer says the job is queued or running
    marker = page.evaluate("""(document.getElementById('plot-N').layout.annotations || [])
        .map(a => a.text).filter(t => t.startsWith('snapshot'))""")
    assert marker == ["snapshot (last)"], marker
    assert "the last" in page.inner_text("#snap-label")
    note = page.inner_text("#submit-note")
    assert "Queued as" not in note and "Running as" not in note, note
    assert page.console.errors == []
