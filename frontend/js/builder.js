// Scene builder: a form over the scene JSON, driven by /api/schema/scene (docs/model.md §5).
// Every input names its scene path in data-path ("stages[0].until.t"); a 422 from the lab
// names the same paths, so its message lands next to the field.

import { api, ApiError, downloadText, el, TERMINAL } from "./api.js";

const fmt = (v) => {
  if (v === null || v === undefined) return "";
  if (typeof v !== "number") return String(v);
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) {
    const [m, e] = v.toExponential().split("e");
    return `${parseFloat(m)}e${parseInt(e, 10)}`;
  }
  return String(v);
};

// ---- paths -------------------------------------------------------------------------------
export function parsePath(p) {
  const out = [];
  for (const part of p.split(".")) {
    const m = part.match(/^([^[\]]+)((?:\[\d+\])*)$/);
    if (!m) return null;
    out.push(m[1]);
    for (const ix of m[2].matchAll(/\[(\d+)\]/g)) out.push(Number(ix[1]));
  }
  return out;
}
const getIn = (o, path) => parsePath(path).reduce((a, k) => (a == null ? undefined : a[k]), o);
function setIn(o, path, v) {
  const ks = parsePath(path);
  let a = o;
  ks.slice(0, -1).forEach((k, i) => {
    if (a[k] == null || typeof a[k] !== "object") a[k] = typeof ks[i + 1] === "number" ? [] : {};
    a = a[k];
  });
  a[ks[ks.length - 1]] = v;
}
function deleteIn(o, path) {
  const ks = parsePath(path);
  const parent = ks.slice(0, -1).reduce((a, k) => (a == null ? undefined : a[k]), o);
  if (parent && typeof parent === "object") delete parent[ks[ks.length - 1]];
}
/** "stages[0].until" -> ["stages[0].until", "stages[0]", "stages"] */
function ancestors(path) {
  const out = [path];
  let p = path;
  while (true) {
    const m = p.match(/^(.*)(\.[^.[\]]+|\[\d+\])$/);
    if (!m || !m[1]) break;
    p = m[1];
    out.push(p);
  }
  return out;
}

// ---- schema ------------------------------------------------------------------------------
let SCHEMA = null;
function resolve(node) {
  let nullable = false;
  let n = node || {};
  for (let guard = 0; guard < 8; guard++) {
    if (n.$ref) {
      n = { ...SCHEMA.$defs[n.$ref.split("/").pop()], ...Object.fromEntries(
        Object.entries(n).filter(([k]) => k !== "$ref")) };
    } else if (n.anyOf) {
      const rest = n.anyOf.filter((x) => x.type !== "null");
      nullable = nullable || rest.length < n.anyOf.length;
      const { anyOf: _drop, ...meta } = n;
      n = { ...meta, ...(rest[0] || {}) };
    } else break;
  }
  return { ...n, nullable };
}
export function schemaAt(path) {
  if (!SCHEMA) return null;
  let node = resolve(SCHEMA);
  for (const k of parsePath(path)) {
    if (typeof k === "number") node = resolve(node.items);
    else if (node.properties && node.properties[k]) node = resolve(node.properties[k]);
    else return null;
  }
  return node;
}
/** Client-side check of one value against its schema node; a message or null. */
function checkValue(node, v) {
  if (!node || v === null || v === undefined) return null;
  if (typeof v === "number") {
    if (node.type === "integer" && !Number.isInteger(v)) return "must be a whole number";
    if (node.minimum !== undefined && v < node.minimum) return `must be ≥ ${node.minimum}`;
    if (node.maximum !== undefined && v > node.maximum) return `must be ≤ ${node.maximum}`;
    if (node.exclusiveMinimum !== undefined && v <= node.exclusiveMinimum) return `must be > ${node.exclusiveMinimum}`;
    if (node.exclusiveMaximum !== undefined && v >= node.exclusiveMaximum) return `must be < ${node.exclusiveMaximum}`;
  }
  if (node.enum && !node.enum.includes(v)) return `must be one of ${node.enum.join(", ")}`;
  return null;
}

// ---- labels for generated fields ----------------------------------------------------------
const LABELS = {
  t: "t (μ₀/σ₀)", t_star: "t*", n_below: "N below", steps: "accepted steps",
  rtol: "relaxed: rtol", window: "relaxed: window (steps)",
  phi_start: "φ start (placement)", phi_target: "φ target (default φ)",
  rate: "rate", gamma0: "γ₀ (amplitude)", omega: "ω (1/time)",
};
/** The effects the scene schema publishes: names in registry order, each with its
 *  description, parameter block, the stop reason when it ends its stage, and a starting block. */
function effectDocs() {
  const node = resolve(schemaAt("stages[0]")?.properties?.effects);
  const names = node.items ? resolve(node.items).enum || [] : [];
  const docs = node["x-effects"] || {};
  return names.map((name) => ({ name, ...(docs[name] || {}) }));
}

/** The fields that place bubbles, and what replaces them in a scene with an initial state. */
const PLACEMENT = {
  n: "the number of bubbles given by the scene's initial state",
  phi: "the gas fraction of the scene's initial state",
  "radius.mean": "not used: the radii are given by the scene's initial state",
  "radius.cv": "not used: the radii are given by the scene's initial state",
};

/** n and φ of an explicit initial state, as the lab derives them when the scene leaves them
 *  out: the number of radii, and the bubbles' area (3D: volume) over the box's. */
function fromInitial(init) {
  const box = init.box, radii = init.radii;
  if (!Array.isArray(box) || !Array.isArray(radii) || !radii.length) return {};
  const dim = box.length;
  const c = dim === 2 ? Math.PI : 4 * Math.PI / 3;
  const vol = box.reduce((a, b) => a * Number(b), 1);
  const phi = radii.reduce((a, r) => a + c * Number(r) ** dim, 0) / vol;
  const out = { n: radii.length };
  if (phi > 0 && phi < 1) out.phi = Number(phi.toPrecision(4));
  return out;
}

/** A menu whose field the scene leaves out shows the schema's default (the value the lab
 *  takes), not a blank: the scene is unchanged until the user picks a value. */
function showDefault(select) {
  if (select.value !== "" || select.selectedIndex >= 0) return; // a value, or the "" option
  const node = schemaAt(select.dataset.path);
  if (node && node.default !== undefined && node.default !== null) select.value = String(node.default);
}

export class Builder {
  constructor(form, { onSubmitted }) {
    this.form = form;
    this.onSubmitted = onSubmitted;
    this.scene = {};
    this.presets = {};
    this.lastGstar = null;
    this.uid = 0;
    this.holds = 1; // index.html starts the builder disabled: ready() lets go of that hold
    this.isReady = false;
    this.noteJob = null; // the job the note beside Run speaks of ("Queued as …")
  }

  /** Keep the builder disabled (every field and the Run button, with `text` beside Run)
   *  while what it is about to show is loading: an edit made meanwhile would be overwritten.
   *  Returns the function that lets go of this hold; the form is enabled when none is left
   *  (the page starts with one, index.html's, let go of by ready()). */
  hold(text) {
    this.holds += 1;
    this.setBusy(true, text);
    let held = true;
    return () => {
      if (!held) return;
      held = false;
      this.holds -= 1;
      if (this.holds <= 0) this.setBusy(false);
    };
  }

  /** The presets and the schema are in place (and the scene to show): enable the builder. */
  ready() {
    if (this.isReady) return;
    this.isReady = true;
    this.holds -= 1;
    if (this.holds <= 0) this.setBusy(false);
  }

  setBusy(on, text) {
    const body = this.form.querySelector("#builder-body");
    const note = this.form.querySelector("#submit-note");
    body.disabled = on;
    this.form.setAttribute("aria-busy", String(on));
    this.form.dataset.ready = on ? "" : "1";
    if (on && text) {
      note.textContent = text;
      this.busyText = text;
    } else if (!on) {
      // the loading text goes; what was written there since ("Showing the scene of …") stays
      if (note.textContent === (this.busyText ?? note.dataset.loading)) note.textContent = "";
      this.busyText = null;
    }
  }

  async init() {
    const [schema, presets] = await Promise.all([api.schema(), api.presets()]);
    SCHEMA = schema;
    this.presets = presets.presets || presets;
    const sel = this.form.querySelector("#preset");
    sel.replaceChildren(...Object.entries(this.presets).map(([k, s]) =>
      el("option", { value: k, text: `${k} — ${s.name}` })));
    sel.value = "quick" in this.presets ? "quick" : Object.keys(this.presets)[0];
    sel.addEventListener("change", () => this.load(structuredClone(
      sel.value === "" && this.runScene ? this.runScene : this.presets[sel.value])));
    this.addIntegratorFields();
    this.applySchemaHints();
    this.form.addEventListener("input", (e) => this.onInput(e));
    this.form.addEventListener("change", (e) => this.onInput(e));
    this.form.addEventListener("submit", (e) => { e.preventDefault(); this.submit(); });
    this.form.querySelector("#add-stage").addEventListener("click", () => {
      this.scene.stages = this.scene.stages || [];
      this.scene.stages.push({ effects: ["elastic"], until: { t: 100 } });
      this.render();
      this.form.querySelector(`[data-path="stages[${this.scene.stages.length - 1}]"] input`)?.focus();
    });
    this.form.querySelector("#f-gstar-on").addEventListener("change", (e) => {
      this.scene.probes = this.scene.probes || {};
      if (e.target.checked) {
        this.scene.probes.gstar = this.lastGstar || { at_t_star: [1, 3, 10], damping: "contact",
          omega: { min: 1e-5, max: 10, points: 40 } };
      } else {
        this.lastGstar = this.scene.probes.gstar;
        delete this.scene.probes.gstar;
      }
      this.render();
    });
    this.form.querySelector("#json-apply").addEventListener("click", () => this.applyJson());
    this.form.querySelector("#json-copy").addEventListener("click", () =>
      downloadText("scene.json", JSON.stringify(this.scene, null, 2), "application/json"));
    this.load(structuredClone(this.presets[sel.value]));
  }

  /** The integrator methods the schema offers (the page lists pc2 and euler; quasistatic and
   *  any later one come from the schema), and the quasistatic parameters (integrator.quasistatic),
   *  shown when the scene or a stage uses that method. */
  addIntegratorFields() {
    const sel = this.form.querySelector("#f-method");
    const node = schemaAt("integrator.method");
    if (!sel || !node || !node.enum) return;
    const labels = Object.fromEntries([...sel.options].map((o) => [o.value, o.textContent]));
    labels.quasistatic = labels.quasistatic || "quasistatic (ε → 0)";
    sel.replaceChildren(...node.enum.map((v) => el("option", { value: v, text: labels[v] || v })));
    // what the quasistatic method is and costs, beside the menu while it is chosen
    if (node.enum.includes("quasistatic") && !this.form.querySelector("#f-method-hint")) {
      sel.setAttribute("aria-describedby", "f-method-hint");
      sel.after(el("span", { id: "f-method-hint", class: "help", hidden: true,
        text: "the ε → 0 limit; costs about 8× a pc2 run at ε = 1e-3 at N = 300–1000, 30× at N = 3000" }));
    }
    const qs = schemaAt("integrator.quasistatic");
    if (!qs || !qs.properties || this.form.querySelector("#qs-fields")) return;
    const grid = el("div", { class: "subgrid", id: "qs-fields", "data-show": "quasistatic",
                             "data-path": "integrator.quasistatic" },
      el("div", { class: "subhead", text: "quasistatic parameters" }),
      el("span", { class: "field-error", "data-err-slot": "integrator.quasistatic" }));
    for (const [key, sub] of Object.entries(qs.properties)) {
      grid.append(this.genField(`integrator.quasistatic.${key}`, resolve(sub), key,
                                "quasistatic", "integrator.quasistatic"));
    }
    sel.closest(".grid2").after(grid);
  }

  /** The methods in use: the scene's, the stages' own, and pc2 for the mechanical stages of a
   *  quasistatic scene. */
  methodsInUse() {
    const m = getIn(this.scene, "integrator.method") || "pc2";
    const out = new Set([m]);
    if (m === "quasistatic") out.add("pc2");
    for (const st of this.scene.stages || []) {
      if (st.integrator && st.integrator.method) out.add(st.integrator.method);
    }
    return out;
  }

  /** Field titles/ranges from the schema (descriptions become tooltips). */
  applySchemaHints() {
    for (const inp of this.form.querySelectorAll("[data-path]")) {
      if (!["INPUT", "SELECT"].includes(inp.tagName)) continue;
      const node = schemaAt(inp.dataset.path);
      if (node && node.description && !inp.title) inp.title = node.description;
    }
  }

  /** Mark a scene that is not a preset (a run's, or pasted JSON) in the preset list, as its
   *  first entry: the list then names what the form shows, and choosing any preset after it
   *  is a change that loads that preset. Choosing the entry again brings this scene back. */
  markScene(label, scene) {
    const sel = this.form.querySelector("#preset");
    let opt = sel.querySelector('option[data-from-run]');
    if (!opt) {
      opt = el("option", { value: "", "data-from-run": "1" });
      sel.prepend(opt);
    }
    opt.textContent = label;
    sel.value = "";
    this.runScene = structuredClone(scene);
  }

  /** Show the scene of a job (the open run after a page reload), marked in the preset list. */
  loadFromRun(scene, jobId) {
    this.markScene(`— scene of run ${jobId.slice(0, 8)} —`, scene);
    this.load(scene);
    this.form.querySelector("#submit-note").textContent =
      `Showing the scene of the open run ${jobId.slice(0, 8)}.`;
    this.noteJob = null;
  }

  load(scene) {
    this.scene = scene;
    this.lastGstar = null;
    this.clearErrors();
    this.render();
  }

  render() {
    const s = this.scene;
    for (const inp of this.form.querySelectorAll("[data-path]")) {
      if (!["INPUT", "SELECT"].includes(inp.tagName) || inp.closest("#stages")) continue;
      if (inp === document.activeElement && inp.dataset.dirty) continue;
      const v = getIn(s, inp.dataset.path);
      inp.value = inp.dataset.type === "floatlist" ? (v || []).map(fmt).join(", ") : fmt(v);
      if (inp.tagName === "SELECT") showDefault(inp);
      if (!inp.dataset.nullable && inp.tagName === "INPUT") {
        const node = schemaAt(inp.dataset.path);
        const dflt = node && node.default !== undefined && node.default !== null;
        inp.placeholder = dflt ? `default ${fmt(node.default)}` : "";
      }
    }
    this.renderPlacement();
    const methods = this.methodsInUse();
    for (const f of this.form.querySelectorAll("[data-show]")) f.hidden = !methods.has(f.dataset.show);
    const hint = this.form.querySelector("#f-method-hint");
    if (hint) hint.hidden = getIn(s, "integrator.method") !== "quasistatic";
    const gOn = !!getIn(s, "probes.gstar");
    this.form.querySelector("#f-gstar-on").checked = gOn;
    for (const inp of this.form.querySelectorAll("#gstar-fields input, #gstar-fields select")) {
      inp.disabled = !gOn;
    }
    this.renderStages();
    this.syncJson();
  }

  /** A scene with an explicit initial state places no bubbles: n and φ follow from it (the
   *  lab's copy of such a scene shows them), the radius distribution does not apply. Those
   *  fields are read-only then, and say why. */
  renderPlacement() {
    const given = !!this.scene.initial;
    const derived = given ? fromInitial(this.scene.initial) : {};
    for (const path of Object.keys(PLACEMENT)) {
      const inp = this.form.querySelector(`[data-path="${path}"]`);
      if (!inp) continue;
      if (inp.dataset.hint === undefined) inp.dataset.hint = inp.title || "";
      inp.disabled = given;
      inp.title = given ? `${PLACEMENT[path]} (initial.positions, initial.radii)` : inp.dataset.hint;
      if (given && path.startsWith("radius")) {
        inp.value = "";
        inp.placeholder = "from initial.radii";
      } else if (given && derived[path] !== undefined) {
        inp.placeholder = `${derived[path]} (from initial)`;  // what the lab will take
      }  // (otherwise render() has just set the field's own placeholder)
    }
  }

  syncJson() {
    const ta = this.form.querySelector("#scene-json");
    if (ta !== document.activeElement) ta.value = JSON.stringify(this.scene, null, 2);
  }

  applyJson() {
    const ta = this.form.querySelector("#scene-json");
    try {
      this.scene = JSON.parse(ta.value);
      this.markScene("— pasted scene —", this.scene);
      this.clearErrors();
      this.render();
    } catch (err) {
      this.showErrors([{ field: "(json)", msg: `not valid JSON: ${err.message}` }]);
    }
  }

  // ---- stages ---------------------------------------------------------------------------
  renderStages() {
    const box = this.form.querySelector("#stages");
    const focusPath = document.activeElement?.dataset?.path || document.activeElement?.dataset?.effect;
    const effects = effectDocs();
    const stages = this.scene.stages || [];
    box.replaceChildren(...stages.map((st, k) => this.stageEl(st, k, effects, stages.length)));
    if (!stages.length) {
      box.append(el("p", { class: "help", text: "No stages: the given state is only measured (probes at t* = 0)." }));
    }
    if (focusPath) {
      const again = box.querySelector(`[data-path="${focusPath}"], [data-effect="${focusPath}"]`);
      if (again) again.focus();
    }
  }

  stageEl(st, k, effects, count) {
    const base = `stages[${k}]`;
    const on = new Set(st.effects || []);
    const idp = () => `sf${++this.uid}`;
    const move = (d) => {
      const arr = this.scene.stages;
      [arr[k], arr[k + d]] = [arr[k + d], arr[k]];
      this.render();
    };
    const head = el("div", { class: "stage-head" },
      el("strong", { text: `Stage ${k + 1}` }),
      el("button", { type: "button", class: "small", "aria-label": `move stage ${k + 1} up`,
                     disabled: k === 0, onclick: () => move(-1) }, "↑"),
      el("button", { type: "button", class: "small", "aria-label": `move stage ${k + 1} down`,
                     disabled: k === count - 1, onclick: () => move(1) }, "↓"),
      el("button", { type: "button", class: "small danger", "aria-label": `remove stage ${k + 1}`,
                     onclick: () => { this.scene.stages.splice(k, 1); this.render(); } }, "✕"));
    const effBox = el("div", { class: "effects", role: "group", "aria-label": `effects of stage ${k + 1}`,
                               "data-path": `${base}.effects` });
    for (const { name, description } of effects) {
      const id = idp();
      const cb = el("input", { type: "checkbox", id, "data-effect": `${base}:${name}`, checked: on.has(name) });
      cb.addEventListener("change", () => this.toggleEffect(k, name, cb.checked));
      effBox.append(el("label", { class: `effect${on.has(name) ? " on" : ""}`, for: id,
                                  title: description || name }, cb, name));
    }
    const offList = effects.map((e) => e.name).filter((e) => !on.has(e));
    const summary = el("div", { class: "effect-summary" },
      `Runs ${[...on].join(" + ") || "nothing"}; off (cost nothing): ${offList.join(", ") || "none"}.`);
    const div = el("div", { class: "stage", "data-path": base }, head, effBox, summary);
    div.append(el("span", { class: "field-error", "data-err-slot": base }));

    // the stage's own integration method (empty: the scene's)
    const stageNode = schemaAt(base) || {};
    const intNode = stageNode.properties && stageNode.properties.integrator
      ? schemaAt(`${base}.integrator.method`) : null;
    if (intNode && intNode.enum) {
      const id = idp();
      const cur = (st.integrator && st.integrator.method) || "";
      const select = el("select", { id, "data-path": `${base}.integrator.method`, "data-type": "string",
                                    "data-null-parent": `${base}.integrator` },
        el("option", { value: "", text: "the scene's integrator" }),
        ...intNode.enum.map((v) => el("option", { value: v, text: v })));
      select.value = cur;
      if (intNode.description) select.title = intNode.description;
      div.append(el("div", { class: "field" }, el("label", { for: id, text: "integrator" }), select,
        el("span", { class: "field-error", "data-err-slot": `${base}.integrator` })));
    }
    // parameter blocks of listed effects (compress, shear, ...)
    for (const name of on) {
      if (!stageNode.properties || !stageNode.properties[name]) continue;
      const node = resolve(stageNode.properties[name]);
      const grid = el("div", { class: "subgrid", "data-path": `${base}.${name}` },
        el("div", { class: "subhead", text: `${name} parameters` }),
        el("span", { class: "field-error", "data-err-slot": `${base}.${name}` }));
      for (const [key, sub] of Object.entries(node.properties || {})) {
        grid.append(this.genField(`${base}.${name}.${key}`, resolve(sub), key, name));
      }
      div.append(grid);
    }
    // stop conditions (optional where a listed effect ends the stage itself)
    const enders = effects.filter((e) => e.ends_stage && on.has(e.name)).map((e) => e.name);
    const until = el("div", { class: "subgrid", "data-path": `${base}.until` },
      el("div", { class: "subhead", text: enders.length ? `until (optional: ${enders.join(", ")} ends the stage)` : "until (first condition met ends the stage)" }),
      el("span", { class: "field-error", "data-err-slot": `${base}.until` }));
    const untilNode = schemaAt(`${base}.until`) || resolve({ $ref: "#/$defs/Until" });
    for (const [key, sub] of Object.entries(untilNode.properties || {})) {
      const r = resolve(sub);
      if (r.type === "object") {
        for (const [k2, s2] of Object.entries(r.properties || {})) {
          until.append(this.genField(`${base}.until.${key}.${k2}`, resolve(s2), k2, "until",
                                     `${base}.until.${key}`));
        }
      } else {
        until.append(this.genField(`${base}.until.${key}`, r, key, "until"));
      }
    }
    div.append(until);
    return div;
  }

  genField(path, node, key, group, nullParent) {
    const id = `sf${++this.uid}`;
    const type = node.type === "integer" ? "int" : node.type === "number" ? "float" : "string";
    let input;
    if (node.enum) {
      input = el("select", { id, "data-path": path, "data-type": "string" },
        ...node.enum.map((v) => el("option", { value: v, text: v })));
    } else {
      input = el("input", { id, "data-path": path, "data-type": type, "data-nullable": "1",
                            inputmode: type === "int" ? "numeric" : "decimal",
                            placeholder: node.default !== undefined && node.default !== null ? `default ${fmt(node.default)}` : "—" });
    }
    if (nullParent) input.dataset.nullParent = nullParent;
    if (node.description) input.title = node.description;
    input.value = fmt(getIn(this.scene, path));
    if (node.enum) showDefault(input);
    const label = node["x-label"] || LABELS[key] || key;
    return el("div", { class: "field" }, el("label", { for: id, text: label }), input);
  }

  toggleEffect(k, name, checked) {
    const st = this.scene.stages[k];
    const set = new Set(st.effects || []);
    if (checked) set.add(name); else set.delete(name);
    const docs = effectDocs();
    const order = docs.map((e) => e.name);
    st.effects = [...set].sort((a, b) => order.indexOf(a) - order.indexOf(b));
    const stageNode = schemaAt(`stages[${k}]`);
    if (stageNode?.properties?.[name]) {
      const example = docs.find((e) => e.name === name)?.example;
      if (checked && !st[name]) st[name] = { ...(example || {}) };
      if (!checked) delete st[name];
    }
    this.render();
  }

  // ---- editing ---------------------------------------------------------------------------
  parseInput(inp) {
    const raw = inp.value.trim();
    const t = inp.dataset.type;
    if (raw === "") {
      if (inp.dataset.nullable || t === "string") return { empty: true };
      const node = schemaAt(inp.dataset.path);
      // left out of the scene: the lab fills in the schema's default (shown as placeholder)
      if (node && node.default !== undefined && node.default !== null) return { empty: true };
      return { error: "a value is required" };
    }
    if (t === "string") return { value: raw };
    if (t === "floatlist") {
      const parts = raw.split(/[\s,;]+/).filter(Boolean).map(Number);
      if (parts.some((x) => !Number.isFinite(x))) return { error: "give numbers separated by commas" };
      return { value: parts };
    }
    const v = Number(raw);
    if (!Number.isFinite(v)) return { error: "not a number" };
    if (t === "int" && !Number.isInteger(v)) return { error: "must be a whole number" };
    return { value: v };
  }

  onInput(e) {
    const inp = e.target;
    if (!inp.dataset || !inp.dataset.path || !["INPUT", "SELECT"].includes(inp.tagName)) return;
    const path = inp.dataset.path;
    const r = this.parseInput(inp);
    this.clearFieldError(path);
    if (r.error) {
      this.placeError(path, r.error);
      return;
    }
    if (r.empty) {
      if (inp.dataset.nullParent) {
        deleteIn(this.scene, path);
        const parent = getIn(this.scene, inp.dataset.nullParent);
        if (parent && Object.keys(parent).length === 0) deleteIn(this.scene, inp.dataset.nullParent);
      } else if (path === "output.radius_pdf.bins") {
        deleteIn(this.scene, "output.radius_pdf");
      } else {
        deleteIn(this.scene, path);
      }
    } else {
      const msg = checkValue(schemaAt(path), r.value);
      if (msg) this.placeError(path, msg);
      setIn(this.scene, path, r.value);
    }
    if (e.type === "change" && (path === "integrator.method" || path === "dim" ||
                                path.endsWith(".integrator.method"))) this.render();
    else this.syncJson();
  }

  /** Client checks of every bound field (the lab's 422 remains the authority). */
  validate() {
    const errs = [];
    for (const inp of this.form.querySelectorAll("input[data-path], select[data-path]")) {
      if (inp.disabled || inp.closest("[hidden]")) continue;
      const r = this.parseInput(inp);
      if (r.error) { errs.push({ field: inp.dataset.path, msg: r.error }); continue; }
      if (r.empty) continue;
      const values = Array.isArray(r.value) ? r.value : [r.value];
      const node = schemaAt(inp.dataset.path);
      const itemNode = node && node.type === "array" ? resolve(node.items) : node;
      for (const v of values) {
        const msg = checkValue(itemNode, v);
        if (msg) { errs.push({ field: inp.dataset.path, msg }); break; }
      }
    }
    return errs;
  }

  // ---- errors ----------------------------------------------------------------------------
  clearErrors() {
    for (const e of this.form.querySelectorAll(".field-error")) e.textContent = "";
    for (const e of this.form.querySelectorAll("[aria-invalid]")) e.removeAttribute("aria-invalid");
    const box = this.form.querySelector("#form-errors");
    box.hidden = true;
    box.replaceChildren();
  }

  clearFieldError(path) {
    const slot = this.form.querySelector(`.field-error[data-err-for="${CSS.escape(path)}"]`);
    if (slot) slot.textContent = "";
    const inp = this.form.querySelector(`[data-path="${CSS.escape(path)}"]`);
    if (inp) inp.removeAttribute("aria-invalid");
  }

  /** Put a message next to the field a path names (or its nearest named ancestor). */
  placeError(field, msg) {
    for (const p of ancestors(field)) {
      const slot = this.form.querySelector(`[data-err-slot="${CSS.escape(p)}"]`);
      const target = this.form.querySelector(`[data-path="${CSS.escape(p)}"]`);
      if (!slot && !target) continue;
      const text = p === field ? msg : `${field.slice(p.length).replace(/^\./, "")}: ${msg}`;
      if (slot) {
        slot.textContent = text;
        target?.setAttribute("aria-invalid", "true");
        return slot;
      }
      let err;
      if (["INPUT", "SELECT"].includes(target.tagName)) {
        const holder = target.closest(".field") || target.parentElement;
        err = holder.querySelector(".field-error");
        if (!err) {
          err = el("span", { class: "field-error", id: `err-${++this.uid}` });
          holder.append(err);
        }
        target.setAttribute("aria-describedby", err.id || (err.id = `err-${++this.uid}`));
      } else {
        err = target.querySelector(":scope > .field-error");
        if (!err) {
          err = el("span", { class: "field-error" });
          const after = target.querySelector(":scope > legend");
          if (after) after.after(err); else target.prepend(err);
        }
      }
      err.dataset.errFor = field;
      err.textContent = text;
      target.setAttribute("aria-invalid", "true");
      return err;
    }
    return null;
  }

  showErrors(errors) {
    this.clearErrors();
    const box = this.form.querySelector("#form-errors");
    const items = [];
    let first = null;
    for (const { field, msg } of errors) {
      const where = this.placeError(field, msg);
      if (where && !first) first = where;
      items.push(el("li", {}, el("code", { text: field }), ` ${msg}`));
    }
    box.replaceChildren(el("strong", { text: errors.length === 1 ? "The scene has a problem:" : `The scene has ${errors.length} problems:` }),
                        el("ul", {}, ...items));
    box.hidden = false;
    const inp = first && (first.closest(".field")?.querySelector("input, select")
                          || first.parentElement?.querySelector("input, select"));
    if (first) first.scrollIntoView({ block: "center", behavior: "instant" });
    if (inp && inp.focus) inp.focus({ preventScroll: true });
  }

  /** The status of job `id` changed: the note beside Run follows the job it announced
   *  ("Queued as …", then "Running as …"), and is cleared once that job has ended (the live
   *  view says how). */
  jobStatus(id, status) {
    if (!id || id !== this.noteJob) return;
    const note = this.form.querySelector("#submit-note");
    if (status === "running") {
      note.textContent = `Running as ${id.slice(0, 8)}.`;
    } else if (TERMINAL.has(status)) {
      note.textContent = "";
      this.noteJob = null;
    }
  }

  async submit() {
    const note = this.form.querySelector("#submit-note");
    const errs = this.validate();
    if (errs.length) {
      this.showErrors(errs);
      note.textContent = "Fix the marked fields first.";
      return;
    }
    this.clearErrors();
    const btn = this.form.querySelector("#run-btn");
    btn.disabled = true;
    note.textContent = "Submitting…";
    try {
      const job = await api.submit(this.scene);
      note.textContent = `Queued as ${job.id.slice(0, 8)}.`;
      this.noteJob = job.id;
      this.onSubmitted(job);
    } catch (err) {
      if (err instanceof ApiError && err.status === 422) {
        this.showErrors(err.fieldErrors());
        note.textContent = "The lab rejected the scene (see the marked fields).";
      } else {
        this.showErrors([{ field: "(scene)", msg: err.message || String(err) }]);
        note.textContent = "Could not submit.";
      }
    } finally {
      btn.disabled = false;
    }
  }
}
