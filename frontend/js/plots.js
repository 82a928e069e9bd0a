/* foamlab plots: the figures of the dashboard and of `foamlab report`.
 *
 * A classic script (not a module) so that `foamlab report` can inline it into one
 * self-contained HTML file; it defines `window.FoamPlots`. Needs `window.Plotly`.
 *
 * Units (docs/model.md §1): lengths in box units, t in mu0/sigma0, t* = epsilon t (dimensionless),
 * omega in sigma0/mu0 (or in 1/t* units: omega/epsilon), moduli G in sigma0 per box length.
 */
(function () {
  "use strict";

  const FONT = { family: "system-ui, -apple-system, 'Segoe UI', sans-serif", size: 12 };
  const CONFIG = { responsive: true, displaylogo: false, scrollZoom: false,
                   modeBarButtonsToRemove: ["lasso2d", "select2d"] };
  const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
                   "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22"];
  // viridis, 10 stops
  const VIRIDIS = ["#440154", "#482878", "#3e4989", "#31688e", "#26828e", "#1f9e89",
                   "#35b779", "#6ece58", "#b5de2b", "#fde725"];
  const R_COLOR_MAX = 2.5;   // colour range of R/<R>: 0 .. 2.5

  /** Compact number: 3 significant digits, exponent for very small or large values. */
  function fmt(v, digits) {
    if (v === null || v === undefined || Number.isNaN(v)) return "–";
    const d = digits || 3;
    const a = Math.abs(v);
    if (a === 0) return "0";
    if (a < 1e-3 || a >= 1e5) {
      const [m, e] = v.toExponential(d - 1).split("e");
      return `${parseFloat(m)}e${parseInt(e, 10)}`;
    }
    return String(parseFloat(v.toPrecision(d)));
  }

  function baseLayout(xTitle, yTitle, extra) {
    const lay = {
      font: FONT,
      margin: { l: 62, r: 14, t: 30, b: 48 },
      xaxis: { title: { text: xTitle }, zeroline: false, automargin: true,
               exponentformat: "power" },
      yaxis: { title: { text: yTitle }, zeroline: false, automargin: true,
               exponentformat: "power" },
      legend: { font: { size: 11 }, bgcolor: "rgba(255,255,255,0.7)" },
      hovermode: "closest",
      paper_bgcolor: "rgba(0,0,0,0)",
      plot_bgcolor: "#fff",
      uirevision: "keep",
    };
    return deepMerge(lay, extra || {});
  }

  function deepMerge(a, b) {
    for (const k of Object.keys(b)) {
      if (b[k] && typeof b[k] === "object" && !Array.isArray(b[k]) && a[k]
          && typeof a[k] === "object") deepMerge(a[k], b[k]);
      else a[k] = b[k];
    }
    return a;
  }

  function draw(div, traces, layout, fresh) {
    const node = typeof div === "string" ? document.getElementById(div) : div;
    const empty = !traces.some((t) => t.x && t.x.some((v) => v !== null));
    if (empty) {
      for (const ax of ["xaxis", "yaxis"]) {
        const { range: _r, ...rest } = layout[ax] || {};
        layout[ax] = { ...rest, showticklabels: false, showgrid: false, autorange: true };
      }
      // a fresh view once data comes (plotly would keep the empty figure's ranges)
      layout.uirevision = `${layout.uirevision}-empty`;
    }
    if (fresh && node && node.data) window.Plotly.purge(node);
    return window.Plotly.react(node, traces, layout, CONFIG);
  }

  function emptyNote(text) {
    return [{ text, xref: "paper", yref: "paper", x: 0.5, y: 0.5, showarrow: false,
              font: { color: "#888", size: 13 } }];
  }

  // ---------------------------------------------------------------------------------------
  // bubbles
  /** Circles of the snapshot, coloured by R/<R>; periodic images drawn across the edges.
   *  snap: {positions: flat [n*dim] or [[x,y(,z)]], radii: [n], dim, box, tilt, t, t_star}.
   *  3D: the slice z = Lz/2 (each cut bubble as a circle of radius sqrt(R^2 - dz^2)). */
  function bubbles(div, snap, opts) {
    const o = opts || {};
    if (!snap || !snap.radii || snap.radii.length === 0) {
      return draw(div, [], baseLayout("x (box units)", "y (box units)",
        { annotations: emptyNote(snap ? "no bubbles" : "no snapshot yet") }));
    }
    const dim = snap.dim || (snap.box ? snap.box.length : 2);
    const n = snap.radii.length;
    const pos = snap.positions;
    const flat = !(pos.length && Array.isArray(pos[0]));
    const P = (i, c) => (flat ? pos[i * dim + c] : pos[i][c]);
    const [Lx, Ly] = snap.box;
    const Lz = dim === 3 ? snap.box[2] : 0;
    const shift = (snap.tilt || 0) * Ly;
    let mean = 0;
    for (let i = 0; i < n; i++) mean += snap.radii[i];
    mean /= n;
    const nv = n > 20000 ? 10 : n > 3000 ? 16 : 28;
    const cs = [], sn = [];
    for (let k = 0; k <= nv; k++) {
      cs.push(Math.cos((2 * Math.PI * k) / nv));
      sn.push(Math.sin((2 * Math.PI * k) / nv));
    }
    const nb = VIRIDIS.length;
    const bins = VIRIDIS.map(() => ({ x: [], y: [] }));
    const cx = [], cy = [], cr = [], ctext = [];
    let cut = 0;
    for (let i = 0; i < n; i++) {
      let r = snap.radii[i];
      if (dim === 3) {
        let dz = P(i, 2) - Lz / 2;
        dz -= Lz * Math.round(dz / Lz);
        if (Math.abs(dz) >= r) continue;
        r = Math.sqrt(r * r - dz * dz);
      }
      cut++;
      const x = P(i, 0), y = P(i, 1);
      const rel = snap.radii[i] / mean;
      const b = Math.min(nb - 1, Math.floor((rel / R_COLOR_MAX) * nb));
      const images = [[0, 0]];
      const xs = [0], ys = [0];
      if (x - r < 0) xs.push(Lx);
      if (x + r > Lx) xs.push(-Lx);
      if (y - r < 0) ys.push(Ly);
      if (y + r > Ly) ys.push(-Ly);
      for (const dy of ys) for (const dx of xs) if (dx || dy) images.push([dx, dy]);
      for (const [dx, dy] of images) {
        const ox = x + dx + (dy > 0 ? shift : dy < 0 ? -shift : 0), oy = y + dy;
        const t = bins[b];
        for (let k = 0; k <= nv; k++) {
          t.x.push(ox + r * cs[k]);
          t.y.push(oy + r * sn[k]);
        }
        t.x.push(null);
        t.y.push(null);
      }
      cx.push(x); cy.push(y); cr.push(rel);
      ctext.push(`R = ${fmt(snap.radii[i], 4)}<br>R/⟨R⟩ = ${fmt(rel, 3)}`);
    }
    const traces = bins.map((t, k) => ({
      type: "scatter", mode: "lines", x: t.x, y: t.y, fill: "toself",
      fillcolor: VIRIDIS[k], line: { color: "rgba(20,20,20,0.55)", width: 0.6 },
      hoverinfo: "skip", showlegend: false,
    }));
    traces.push({
      type: "scatter", mode: "markers", x: cx, y: cy, text: ctext,
      hovertemplate: "%{text}<br>x = %{x:.4f}, y = %{y:.4f}<extra></extra>",
      marker: { size: 6, opacity: 0, color: cr, cmin: 0, cmax: R_COLOR_MAX,
                colorscale: VIRIDIS.map((c, k) => [k / (nb - 1), c]),
                colorbar: { title: { text: "R/⟨R⟩", side: "right" }, thickness: 12, len: 0.9 } },
      showlegend: false,
    });
    const where = dim === 3 ? `slice z = L<sub>z</sub>/2 (${cut} of ${n} cut) · ` : "";
    const title = o.title !== undefined ? o.title
      : `${where}N = ${n} · t* = ${fmt(snap.t_star)} · t = ${fmt(snap.t)}`;
    const lay = baseLayout("x (box units)", "y (box units)", {
      title: { text: title, font: { size: 12 }, x: 0.02, xanchor: "left" },
      margin: { l: 56, r: 8, t: 30, b: 44 },
      xaxis: { range: [0, Lx], autorange: false, constrain: "domain", showgrid: false },
      yaxis: { range: [0, Ly], autorange: false, scaleanchor: "x", scaleratio: 1,
               constrain: "domain", showgrid: false },
      shapes: [{ type: "rect", x0: 0, y0: 0, x1: Lx, y1: Ly,
                 line: { color: "#333", width: 1 } }],
      plot_bgcolor: "#f4f4f4",
      uirevision: `${o.uirevision || "bubbles"}-${Lx}-${Ly}`,
    });
    // a new box (compression) starts a fresh figure: plotly keeps constrained ranges otherwise
    const node = typeof div === "string" ? document.getElementById(div) : div;
    const boxKey = `${Lx}x${Ly}`;
    const fresh = node && node.dataset.box !== boxKey;
    if (node) node.dataset.box = boxKey;
    return draw(div, traces, lay, fresh);
  }

  // ---------------------------------------------------------------------------------------
  // series
  const SERIES = {
    R: { col: "mean_R_over_R_in", y: "⟨R⟩/R<sub>in</sub>", log: true },
    N: { col: "N", y: "N (bubbles)", log: true },
    A: { col: "mean_A", y: "⟨A⟩ (box units<sup>D−1</sup>)", log: true },
    z: { col: "z", y: "z (rattlers removed)", log: false },
    phi: { col: "phi", y: "φ", log: false },
    energy: { col: "energy", y: "U (σ<sub>0</sub>·box units)", log: true },
    pressure: { col: "pressure", y: "p (σ<sub>0</sub>/box length)", log: true },
  };
  const XMODES = {
    t_star: { col: "t_star", title: "t* = εt (coarsening age, dimensionless)", log: true },
    t: { col: "t", title: "t (μ<sub>0</sub>/σ<sub>0</sub>)", log: false },
    t_log: { col: "t", title: "t (μ<sub>0</sub>/σ<sub>0</sub>)", log: true },
  };

  /** Points (x, y) of a series for an x mode, dropping what a log axis cannot show. */
  function seriesXY(series, key, xmode) {
    const spec = SERIES[key], xm = XMODES[xmode];
    const xs = series[xm.col] || [], ys = series[spec.col] || [];
    const x = [], y = [];
    for (let i = 0; i < xs.length; i++) {
      const a = xs[i], b = ys[i];
      if (a === null || b === null || a === undefined || b === undefined) continue;
      if (xm.log && !(a > 0)) continue;
      if (spec.log && xm.log && !(b > 0)) continue;
      x.push(a); y.push(b);
    }
    return { x, y };
  }

  /** One series panel. runs: [{label, series: {col: [...]}, dim}]; opts.xmode; opts.marker
   *  {t, t_star, label}: a dotted vertical line at that time. */
  function series(div, key, runs, opts) {
    const o = opts || {};
    let xmode = o.xmode || "t_star";
    const any = (m) => runs.some((r) => seriesXY(r.series, key, m).x.length > 0);
    // before coarsening starts t* is 0: fall back to t so the preparation is visible
    if (xmode === "t_star" && !any("t_star") && any("t")) xmode = "t";
    const spec = SERIES[key], xm = XMODES[xmode];
    const traces = runs.map((r, k) => {
      const { x, y } = seriesXY(r.series, key, xmode);
      return { type: "scattergl", mode: x.length > 60 ? "lines" : "lines+markers", x, y,
               name: r.label || "run", line: { color: r.color || PALETTE[k % PALETTE.length],
                                             width: 1.8 },
               marker: { size: 4 },
               hovertemplate: `${xmode === "t_star" ? "t*" : "t"} = %{x:.4g}<br>%{y:.4g}` +
                              "<extra>%{fullData.name}</extra>" };
    });
    const shapes = [], annotations = [];
    if (key === "z") {
      const dims = [...new Set(runs.map((r) => r.dim || 2))];
      for (const d of dims) {
        shapes.push({ type: "line", xref: "paper", x0: 0, x1: 1, y0: 2 * d, y1: 2 * d,
                      line: { color: "#555", dash: "dash", width: 1.2 } });
        annotations.push({ xref: "paper", x: 1, y: 2 * d, xanchor: "right", yanchor: "bottom",
                           text: `z<sub>c</sub> = 2D = ${2 * d}`, showarrow: false,
                           font: { size: 11, color: "#555" } });
      }
    }
    let yrange = null;
    if (key === "z") {
      const ys = traces.flatMap((t) => t.y).concat(shapes.map((sh) => sh.y0));
      const lo = Math.min(...ys), hi = Math.max(...ys), pad = 0.08 * Math.max(hi - lo, 0.5);
      yrange = [lo - pad, hi + pad];
    }
    // opts.marker {t, t_star, label}: a vertical line at that time (the snapshot shown)
    const mx = o.marker ? o.marker[xm.col] : null;
    if (Number.isFinite(mx) && (!xm.log || mx > 0)) {
      shapes.push({ type: "line", xref: "x", yref: "paper", x0: mx, x1: mx, y0: 0, y1: 1,
                    line: { color: "#c2410c", dash: "dot", width: 1.4 }, name: "snapshot" });
      annotations.push({ xref: "x", yref: "paper", x: xm.log ? Math.log10(mx) : mx, y: 1,
                         yanchor: "bottom", text: o.marker.label || "snapshot", showarrow: false,
                         font: { size: 10, color: "#c2410c" } });
    }
    if (!traces.some((t) => t.x.length)) annotations.push(...emptyNote("no data yet"));
    const lay = baseLayout(xm.title, spec.y, {
      xaxis: { type: xm.log ? "log" : "linear" },
      yaxis: { type: spec.log && xm.log ? "log" : "linear", ...(yrange ? { range: yrange } : {}) },
      shapes, annotations, showlegend: runs.length > 1,
      legend: { x: 0.01, y: 0.01, xanchor: "left", yanchor: "bottom" },
      uirevision: `${o.uirevision || key}-${xmode}`,
    });
    if (o.title) lay.title = { text: o.title, font: { size: 12 }, x: 0.02, xanchor: "left" };
    return draw(div, traces, lay);
  }

  // ---------------------------------------------------------------------------------------
  // radius PDF
  /** pdfs: [{t_star, t, edges, density}] (edges of R/<R>); the last `max` are drawn. */
  function pdf(div, pdfs, opts) {
    const o = opts || {};
    const list = (pdfs || []).slice(-(o.max || 6));
    const traces = list.map((p, k) => {
      const mid = [];
      for (let i = 0; i + 1 < p.edges.length; i++) mid.push(0.5 * (p.edges[i] + p.edges[i + 1]));
      const c = VIRIDIS[Math.round((k / Math.max(1, list.length - 1)) * (VIRIDIS.length - 1))];
      return { type: "scatter", mode: "lines", x: mid, y: p.density, line: { shape: "hvh",
               color: list.length === 1 ? PALETTE[0] : c, width: k === list.length - 1 ? 2.4 : 1.3 },
               name: `t* = ${fmt(p.t_star)}`,
               hovertemplate: "R/⟨R⟩ = %{x:.3f}<br>P = %{y:.3f}<extra>%{fullData.name}</extra>" };
    });
    const lay = baseLayout("R/⟨R⟩", "P(R/⟨R⟩)", {
      annotations: list.length ? [] : emptyNote("no radius PDF (output.radius_pdf) yet"),
      legend: { x: 0.99, xanchor: "right", y: 0.99 }, uirevision: o.uirevision || "pdf",
    });
    return draw(div, traces, lay);
  }

  // ---------------------------------------------------------------------------------------
  // G*(omega)
  /** Is a gstar record trusted? Records say so (docs/model.md §4): `converged` false or
   *  `shear_stable` false mark it; records from before those fields count as trusted. */
  function gstarTrusted(s) {
    return s.converged !== false && s.shear_stable !== false;
  }

  /** spectra: [{t_star, omega, omega_t_star, g_prime, g_double_prime, g0, tau_r, converged,
   *  shear_stable, unjammed, reason}]; opts.units 'mech' (omega in sigma0/mu0) or 'tstar'
   *  (omega in 1/t*). An untrusted spectrum (not converged, or G0 < 0) is drawn grey and dotted
   *  with its reason on hover; an unjammed one (G = 0, nothing to draw on log axes) gets a
   *  legend entry and a note. */
  function gstar(div, spectra, opts) {
    const o = opts || {};
    const list = spectra || [];
    let units = o.units || "mech";
    if (units === "tstar" && list.some((s) => !s.omega_t_star)) units = "mech";
    const traces = [];
    const notes = [];
    // (no "<" right before "/" in this file: `foamlab report` inlines it in a <script>)
    const esc = (t) => String(t).split("&").join("&amp;").split("<").join("&lt;");
    list.forEach((s, k) => {
      const trusted = gstarTrusted(s);
      const color = !trusted ? "#9a9a9a" : o.colors ? o.colors[k] : PALETTE[k % PALETTE.length];
      const x = units === "tstar" ? s.omega_t_star : s.omega;
      let age = s.label || `t* = ${fmt(s.t_star)}`;
      if (s.unjammed) age += " · unjammed (G = 0)";
      else if (!trusted) age += s.converged === false ? " · not converged" : " · G0 < 0";
      // the reason on hover, one clause a line (hover boxes do not wrap)
      const why = s.reason ? `<br>${s.reason.split("; ").map(esc).join("<br>")}` : "";
      const meta = { converged: s.converged !== false, trusted, unjammed: !!s.unjammed,
                     reason: s.reason || null };
      const clean = (arr) => arr.map((v) => (v > 0 ? v : null));
      const faint = trusted ? 1 : 0.7;
      traces.push({ type: "scatter", mode: "lines+markers", x, y: clean(s.g_prime),
                    name: age, legendgroup: String(k), meta, opacity: faint,
                    line: { color, width: trusted ? 2 : 1.5, dash: trusted ? "solid" : "dot" },
                    marker: { size: 4 },
                    hovertemplate: "ω = %{x:.3g}<br>G′ = %{y:.3g}" + why + "<extra>" + age +
                                   "</extra>" });
      traces.push({ type: "scatter", mode: "lines+markers", x, y: clean(s.g_double_prime),
                    name: `G″ · ${age}`, legendgroup: String(k), showlegend: false, meta,
                    opacity: faint,
                    line: { color, width: trusted ? 1.6 : 1.2, dash: trusted ? "dash" : "dashdot" },
                    marker: { size: 4, symbol: "x" },
                    hovertemplate: "ω = %{x:.3g}<br>G″ = %{y:.3g}" + why + "<extra>" + age +
                                   "</extra>" });
      if (s.unjammed) notes.push(`t* = ${fmt(s.t_star)}: unjammed, G = 0`);
      else if (!trusted) notes.push(`t* = ${fmt(s.t_star)}: ${s.converged === false ? "not converged" : "G0 < 0"} (grey)`);
    });
    const xTitle = units === "tstar" ? "ω (1/t* units: ω/ε)" : "ω (σ<sub>0</sub>/μ<sub>0</sub>)";
    const annotations = list.length ? [] : emptyNote("no G* spectrum yet (probes.gstar)");
    if (notes.length) {
      annotations.push({ text: notes.map(esc).join("<br>"), xref: "paper", yref: "paper",
                         x: 0.99, y: 0.01, xanchor: "right", yanchor: "bottom",
                         showarrow: false, align: "right", font: { size: 10, color: "#666" } });
    }
    const lay = baseLayout(xTitle, "G′, G″ (σ<sub>0</sub>/box length)", {
      xaxis: { type: "log" }, yaxis: { type: "log" },
      annotations,
      legend: { x: 0.01, xanchor: "left", y: 0.99,
                title: { text: "solid G′, dashed G″; grey dotted: not trusted" } },
      showlegend: list.length > 0, uirevision: `${o.uirevision || "g"}-${units}`,
    });
    return draw(div, traces, lay);
  }

  // ---------------------------------------------------------------------------------------
  // accuracy study
  /** rows: accuracy.csv as objects; err: a column (err_mean_R, err_N, err_z). */
  function accuracy(div, rows, err) {
    // one curve per method (and per epsilon when the study varies it)
    const eps = new Set(rows.map((r) => r.epsilon).filter((e) => e !== undefined && !Number.isNaN(e)));
    const keyOf = (r) => (eps.size > 1 ? `${r.method} ε=${fmt(r.epsilon)}` : r.method);
    const methods = [...new Set(rows.map(keyOf))];
    const traces = methods.map((m, k) => {
      const rs = rows.filter((r) => keyOf(r) === m && r.wall_s > 0 && r[err] > 0)
        .sort((a, b) => a.wall_s - b.wall_s);
      return { type: "scatter", mode: "lines+markers+text", name: m,
               x: rs.map((r) => r.wall_s), y: rs.map((r) => r[err]),
               text: rs.map((r) => (Number.isFinite(r.tol) ? `tol ${fmt(r.tol, 2)}`
                                     : Number.isFinite(r.dt) ? `dt ${fmt(r.dt, 2)}` : "")),
               textposition: "top right", textfont: { size: 10 },
               customdata: rs.map((r) => [r.steps, r.rejected]),
               hovertemplate: "wall %{x:.3g} s<br>error %{y:.3g}<br>%{text}<br>steps " +
                              "%{customdata[0]}, rejected %{customdata[1]}<extra>" + m + "</extra>",
               line: { color: PALETTE[k % PALETTE.length] }, marker: { size: 7 } };
    });
    const names = { err_mean_R: "error of ⟨R⟩(t*) (relative)", err_N: "error of N(t*) (relative)",
                    err_z: "error of z(t*)", err_mean_R_same_N: "error of ⟨R⟩ at equal N (relative)",
                    dt_star_removal: "removal times: max shift in t*" };
    const lay = baseLayout("wall time (s)", names[err] || err, {
      xaxis: { type: "log" }, yaxis: { type: "log" },
      annotations: traces.some((t) => t.x.length) ? [] : emptyNote("no positive values to show"),
      uirevision: `acc-${err}`,
    });
    return draw(div, traces, lay);
  }

  /** Decode the service's compact snapshot (base64 little-endian float32/int32). */
  function decodeSnapshot(d) {
    if (d.encoding !== "base64") return d;
    const dec = (s, T) => {
      const bin = atob(s);
      const u8 = new Uint8Array(bin.length);
      for (let i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
      return new T(u8.buffer);
    };
    return { ...d, positions: dec(d.positions, Float32Array), radii: dec(d.radii, Float32Array),
             ids: d.ids ? dec(d.ids, Int32Array) : null, encoding: "decoded" };
  }

  window.FoamPlots = { bubbles, series, pdf, gstar, gstarTrusted, accuracy, decodeSnapshot, fmt,
                       SERIES, XMODES, PALETTE, seriesXY, emptyNote };
})();
