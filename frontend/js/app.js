// foamlab dashboard: wires the scene builder, the live view, the runs list, the accuracy
// panel and the sweeps view together. Plain ES modules, no build step.

import { api } from "./api.js";
import { Accuracy } from "./accuracy.js";
import { Analysis } from "./analysis.js";
import { Builder } from "./builder.js";
import { Live } from "./live.js";
import { Runs } from "./runs.js";
import { Sweeps } from "./sweeps.js";

const $ = (id) => document.getElementById(id);

function banner(text) {
  const b = $("banner");
  b.textContent = text;
  b.hidden = !text;
}

// ---- tabs (WAI-ARIA tabs pattern: arrow keys move between tabs) ---------------------------
const TABS = ["live", "runs", "accuracy", "sweeps"];
let active = "live";
function selectTab(name, focus) {
  active = name;
  for (const t of TABS) {
    const tab = $(`tab-${t}`), panel = $(`panel-${t}`);
    const on = t === name;
    tab.setAttribute("aria-selected", String(on));
    tab.tabIndex = on ? 0 : -1;
    panel.hidden = !on;
    if (on && focus) tab.focus();
  }
  if (window.Plotly) {
    for (const d of $(`panel-${name}`).querySelectorAll(".js-plotly-plot")) window.Plotly.Plots.resize(d);
  }
  if (name === "runs") runs.refresh().then(() => runs.drawOverlay());
  if (name === "accuracy") accuracy.redraw();
  if (name === "sweeps") sweeps.redraw();
  // "#/live", not "#live": a fragment naming an element id (div#live) would make the browser
  // scroll to that element when the page finishes loading
  history.replaceState(null, "", `#/${name}`);
}
for (const t of TABS) {
  const tab = $(`tab-${t}`);
  tab.addEventListener("click", () => selectTab(t));
  tab.addEventListener("keydown", (e) => {
    const i = TABS.indexOf(t);
    if (e.key === "ArrowRight") selectTab(TABS[(i + 1) % TABS.length], true);
    else if (e.key === "ArrowLeft") selectTab(TABS[(i + TABS.length - 1) % TABS.length], true);
    else if (e.key === "Home") selectTab(TABS[0], true);
    else if (e.key === "End") selectTab(TABS[TABS.length - 1], true);
    else return;
    e.preventDefault();
  });
}

// ---- parts ----------------------------------------------------------------------------
// the header's counts follow what the dashboard sees happen (a job submitted, started,
// finished, cancelled), not only the 5 s poll
let healthTimers = [];
function healthSoon() {
  // at once, and again a moment later (the lab may count a run that just ended until its
  // worker is free)
  for (const t of healthTimers) clearTimeout(t);
  healthTimers = [100, 1000, 2500].map((ms) => setTimeout(health, ms));
}
const analysis = new Analysis();
const live = new Live($("live"), { onChange: (run) => { runs.setCurrent(run.id); runs.refresh(); analysis.job(run.id, run.status); },
                                   onStatus: (st) => {
                                     healthSoon();
                                     runs.refresh();
                                     if (live.run) { analysis.job(live.run.id, st); builder.jobStatus(live.run.id, st); }
                                   } });
// Open (or Follow) in the Runs tab: the live view follows the run and the builder shows its
// scene, ready to edit and run again
let builderReady = Promise.resolve();
/** The live view, scrolled into sight (the page is one scroll area: after pressing Run at
 *  the foot of a long scene the plots would be above the window). */
function showLive() {
  selectTab("live");
  if ($("panel-live").getBoundingClientRect().top < 0) window.scrollTo(0, 0);
}
async function openRun(id) {
  live.open(id);
  showLive();
  // the builder is about to show the run's scene: no edits until it does
  const release = builder.hold(`Loading the scene of run ${id.slice(0, 8)}…`);
  try {
    const [scene] = await Promise.all([api.scene(id), builderReady.catch(() => {})]);
    if (live.run && live.run.id === id) builder.loadFromRun(scene, id);
  } catch {
    /* the live view reports a lab that cannot be reached */
  } finally {
    release();
  }
}
/** A job is deleted from the lab (in the Runs or the Sweeps view): every view lets go of it. */
function jobDeleted(id) {
  live.deleted(id);
  accuracy.deleted(id);
  if ($("an-job").dataset.jobId === id) analysis.job(null);
}
const runs = new Runs({ onOpen: (id) => { openRun(id); },
                        onStatusChange: () => healthSoon(),
                        onOpenStudy: (id) => { accuracy.open(id); selectTab("accuracy"); },
                        onDeleted: (id) => jobDeleted(id),
                        isActive: () => active === "runs" });
const builder = new Builder($("scene-form"), {
  onSubmitted: (job) => { live.open(job.id); showLive(); runs.refresh(); healthSoon(); },
});
const accuracy = new Accuracy({
  getScene: () => (builder.scene && Object.keys(builder.scene).length ? structuredClone(builder.scene) : null),
  onSubmitted: () => { runs.refresh(); healthSoon(); },
  onSceneErrors: (errs) => builder.showErrors(errs),
});

const sweeps = new Sweeps({
  getScene: () => (builder.scene && Object.keys(builder.scene).length ? structuredClone(builder.scene) : null),
  onOpen: (id) => { openRun(id); },
  onSubmitted: () => { runs.refresh(); healthSoon(); },
  onSceneErrors: (errs) => builder.showErrors(errs),
  onReload: (sw) => analysis.sweep(sw),
  onDeleted: (id) => jobDeleted(id),
});

if (window.__plotlyMissing || !window.Plotly) {
  banner("plotly.js could not be loaded from /vendor/plotly.min.js: the plots are off. " +
         "Is the Python package 'plotly' installed where the lab runs?");
}

// requests overlap (the 5 s poll and healthSoon's): an answer older than the one shown is
// dropped, or a poll sent just before a job started would put "0 running" back until the next
let healthAsked = 0, healthShown = 0;
async function health() {
  const h = $("health");
  const seq = ++healthAsked;
  let d = null;
  try {
    d = await api.health();
  } catch {
    d = null;
  }
  if (seq < healthShown) return;
  healthShown = seq;
  if (d) {
    h.textContent = `lab ${d.version || ""}: ${d.running} running, ${d.queued} queued, ${d.workers} workers`;
    h.className = "health ok";
  } else {
    h.textContent = "lab unreachable";
    h.className = "health bad";
  }
}
health();
setInterval(health, 5000);

// after a reload the live view reopens its run; the builder then shows that run's scene
// (not the default preset), so what is on screen belongs together
const restored = live.restore() ? live.run.id : null;
// The builder stays disabled (index.html) until what it shows first is in place: an edit
// made before would be overwritten by the preset (or the run's scene) loading.
builderReady = builder.init();
builderReady
  .then(async () => {
    if (!restored) return;
    try {
      const scene = await api.scene(restored);
      if (live.run && live.run.id === restored) builder.loadFromRun(scene, restored);
    } catch {
      /* the run is gone or the lab cannot be reached: the preset stays */
    }
  })
  .then(() => builder.ready(), (err) => {
    banner(`Could not load presets or the scene schema: ${err.message}`);
    builder.setBusy(true, "The builder is off: the presets or the scene schema could not be " +
                          "loaded. Reload the page to try again.");
  });
accuracy.restore();
sweeps.restore();
runs.refresh();
const hash = location.hash.replace(/^#\/?/, "");
selectTab(TABS.includes(hash) ? hash : "live");
window.foamlab = { live, runs, builder, accuracy, sweeps, analysis, selectTab, health };
