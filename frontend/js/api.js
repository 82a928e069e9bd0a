// Small helpers around the lab's HTTP API (docs/model.md §6).

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
  /** [{field, msg}] for a 422 naming fields; otherwise one entry. */
  fieldErrors() {
    if (Array.isArray(this.detail)) {
      return this.detail.map((e) => ({
        field: e.field ?? (Array.isArray(e.loc) ? e.loc.filter((x) => x !== "body").join(".") : "(scene)"),
        msg: e.msg ?? String(e),
      }));
    }
    return [{ field: "(scene)", msg: this.message }];
  }
}

/** One API call: JSON in and out; a non-2xx answer throws ApiError with the lab's detail. */
export async function request(method, url, body, headers) {
  const opts = { method, headers: { Accept: "application/json", ...(headers || {}) } };
  if (body !== undefined) {
    if (body instanceof Blob || body instanceof ArrayBuffer) {
      opts.body = body;
    } else {
      opts.body = JSON.stringify(body);
      opts.headers["Content-Type"] = "application/json";
    }
  }
  const r = await fetch(url, opts);
  const ctype = r.headers.get("content-type") || "";
  const data = ctype.includes("json") ? await r.json() : await r.text();
  if (!r.ok) throw new ApiError(r.status, data && data.detail !== undefined ? data.detail : data);
  return data;
}

export const api = {
  health: () => request("GET", "/api/health"),
  presets: () => request("GET", "/api/presets"),
  schema: () => request("GET", "/api/schema/scene"),
  jobs: () => request("GET", "/api/jobs?limit=200"),
  job: (id) => request("GET", `/api/jobs/${id}`),
  scene: (id) => request("GET", `/api/jobs/${id}/scene`),
  submit: (scene) => request("POST", "/api/jobs", scene),
  cancel: (id) => request("POST", `/api/jobs/${id}/cancel`),
  remove: (id) => request("DELETE", `/api/jobs/${id}`),
  submitAccuracy: (body) => request("POST", "/api/accuracy", body),
  accuracy: (id) => request("GET", `/api/jobs/${id}/accuracy`),
  series: (id) => request("GET", `/api/jobs/${id}/series`),
  gstar: (id) => request("GET", `/api/jobs/${id}/gstar`),
  snapshots: (id) => request("GET", `/api/jobs/${id}/snapshots`),
  snapshot: (id, k) => request("GET", `/api/jobs/${id}/snapshots/${k}?format=f32`),
  importArchive: (blob) => request("POST", "/api/jobs/import", blob,
                                   { "Content-Type": "application/zip" }),
};

export const TERMINAL = new Set(["completed", "failed", "cancelled"]);

export function downloadText(name, text, type) {
  const url = URL.createObjectURL(new Blob([text], { type: type || "text/plain" }));
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// the columns of GET /api/jobs/{id}/gstar?format=csv (docs/service.md), in its order
const GSTAR_COLUMNS = ["index", "t", "t_star", "t_star_target", "omega", "omega_t_star",
  "g_prime", "g_double_prime", "g0", "g_aff", "tau_r", "n_rattlers", "damping", "converged",
  "unjammed", "shear_stable", "max_force", "min_eigenvalue", "fire_steps", "newton_steps",
  "pushes", "reason"];

// G* spectra as the API's CSV: a row per (spectrum, frequency), the per-spectrum values
// repeated, "nan" where a value is absent, booleans as true / false, text quoted where it
// holds a comma, a quote or a line break
export function gstarCsv(spectra) {
  const cell = (v) => {
    if (v === null || v === undefined || (typeof v === "number" && Number.isNaN(v))) return "nan";
    if (typeof v === "boolean") return v ? "true" : "false";
    if (typeof v === "number") return v === Infinity ? "inf" : v === -Infinity ? "-inf" : String(v);
    const t = String(v);
    return /[",\r\n]/.test(t) ? `"${t.replaceAll('"', '""')}"` : t;
  };
  const lines = [GSTAR_COLUMNS.join(",")];
  spectra.forEach((s, k) => {
    (s.omega || []).forEach((_, i) => {
      lines.push(GSTAR_COLUMNS.map((c) => {
        let v = c === "index" && (s.index === null || s.index === undefined) ? k : s[c];
        if (Array.isArray(v)) v = i < v.length ? v[i] : null;
        return cell(v);
      }).join(","));
    });
  });
  return lines.join("\r\n") + "\r\n";
}

export function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

export function fmtDuration(s) {
  if (!Number.isFinite(s) || s < 0) return "?";
  if (s < 60) return `${s.toFixed(s < 10 ? 1 : 0)} s`;
  const m = Math.floor(s / 60), r = Math.round(s % 60);
  if (m < 60) return `${m} min ${r} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

/**
 * Follow a job's event stream (GET /api/jobs/{id}/events, SSE): the one follower of the
 * dashboard. Each event id is handled once, in increasing order: ids at or below `after`, or
 * replayed after a reconnect, are skipped, so nothing is counted twice.
 *
 * handlers: {kind: (data, id) => void}; a "done" event closes the stream after its handler.
 * onEvent(lastId): after every handled event. onConnect(after): each time a stream opens
 * (after = the id it resumes from). onOpen(): the connection is up. onEnded(job): the stream
 * broke and the job is over without a "done" having come (the retry first gets 3 s to
 * deliver what is missing). onJob(job): the job as the lab reports it whenever the stream
 * broke. onLost(): the lab could not be asked; EventSource keeps retrying.
 * A closed stream of a job still running is reopened after 2 s. Returns {close(), lastId}.
 */
export function followJob(id, { after = 0, handlers = {}, onEvent, onConnect, onOpen, onEnded,
                                onJob, onLost } = {}) {
  const f = { lastId: after, done: false, closed: false, es: null };
  const finish = () => { f.done = true; if (f.es) f.es.close(); };
  const connect = () => {
    if (f.closed) return;
    if (onConnect) onConnect(f.lastId);
    const es = new EventSource(`/api/jobs/${id}/events${f.lastId > 0 ? `?after=${f.lastId}` : ""}`);
    f.es = es;
    for (const [kind, fn] of Object.entries(handlers)) {
      es.addEventListener(kind, (ev) => {
        if (f.closed || f.es !== es) return;
        const eid = Number(ev.lastEventId);
        if (Number.isFinite(eid) && eid > 0) {
          if (eid <= f.lastId) return; // already seen (replayed after a reconnect)
          f.lastId = eid;
        }
        let data;
        try { data = JSON.parse(ev.data); } catch { return; }
        if (kind === "done") finish();
        fn(data, f.lastId);
        if (onEvent) onEvent(f.lastId);
      });
    }
    if (!handlers.done) es.addEventListener("done", () => finish());
    es.onopen = () => { if (!f.closed && onOpen) onOpen(); };
    es.onerror = () => {
      if (f.closed || f.done || f.es !== es) return;
      api.job(id).then((job) => {
        if (f.closed || f.done || f.es !== es) return;
        if (onJob) onJob(job);
        const ended = () => { finish(); if (onEnded) onEnded(job); };
        if (TERMINAL.has(job.status)) {
          if (es.readyState !== EventSource.CLOSED) {
            setTimeout(() => { if (!f.closed && !f.done && f.es === es) ended(); }, 3000);
          } else {
            ended();
          }
        } else if (es.readyState === EventSource.CLOSED) {
          setTimeout(() => { if (!f.closed && !f.done && f.es === es) connect(); }, 2000);
        }
      }).catch(() => { if (!f.closed && onLost) onLost(); });
    };
  };
  connect();
  return {
    close() { f.closed = true; if (f.es) f.es.close(); },
    get lastId() { return f.lastId; },
    get done() { return f.done; },
  };
}
