// Time left of a run, from its progress frames (the lab's "progress" events: progress, t,
// t_star, N, stage, steps, wall_s).
//
// The running stage ends at the first of its stop conditions; each one that can be followed
// gives a time left from the rate of its quantity in the last seconds: t* towards
// until.t_star (gas stages), N^(-2/D) towards n_below^(-2/D) (linear in t* while a foam
// coarsens self-similarly), t towards until.t, steps towards until.steps; otherwise the
// stage's own fraction done. Where the rate changes (a coarsening run speeds up as bubbles
// vanish), the steady-rate and the changing-rate estimates bound a range, shown until they
// agree (settled). While N has not moved yet (before the first bubble vanishes) a t* limit
// only bounds the time left. The stage's estimate is the earliest condition's; later stages
// cannot be timed before they start: the text says how many follow.

const GAS = new Set(["gas_film", "gas_bulk"]);
const MAX_SAMPLES = 600;

/** The quantities that can end stage `k` of `scene`: [{name, value(frame), target}]. */
export function stopQuantities(scene, k, first) {
  const stage = scene?.stages?.[k];
  const nst = scene?.stages?.length || 1;
  const out = [];
  const until = stage?.until || {};
  const gas = (stage?.effects || []).some((e) => GAS.has(e));
  if (gas && Number.isFinite(until.t_star)) {
    out.push({ name: "t*", value: (f) => f.t_star, target: until.t_star });
  }
  if (Number.isFinite(until.n_below) && until.n_below >= 1) {
    const a = 2 / (scene.dim || 2);
    out.push({ name: "N", value: (f) => Math.max(f.N, 1) ** -a, target: until.n_below ** -a });
  }
  if (Number.isFinite(until.t) && first) {
    out.push({ name: "t", value: (f) => f.t, target: first.t + until.t });
  }
  if (Number.isFinite(until.steps) && first) {
    out.push({ name: "steps", value: (f) => f.steps - first.steps, target: until.steps });
  }
  // always: the stage's own fraction done (from the run's progress, the mean over stages)
  out.push({ name: "progress", value: (f) => f.progress * nst - k, target: 1, fallback: true });
  return out;
}

/** The rate of q (per active wall second, Eta.add) from the last sample at or before `from`
 *  to the last one at or before `to` (progress frames are sparse: a window is never shorter). */
function rate(q, samples, from, to) {
  let i = 0, j = 0;
  samples.forEach((x, k) => {
    if (x.a <= from) i = k;
    if (x.a <= to) j = k;
  });
  const a = samples[i], b = samples[j];
  const dt = b.a - a.a;
  return dt > 0 ? (q.value(b) - q.value(a)) / dt : NaN;
}

/**
 * Time left (wall seconds) for one quantity: {lo, hi, both} or null (it has not moved).
 * The rate over the last W seconds (W = 4 s, or the stage so far) gives the estimate at a
 * steady rate; where the W seconds before went at another rate, the rate is taken to keep
 * changing at that pace (exponentially): an accelerating run (fewer bubbles, cheaper steps)
 * ends sooner, a slowing one later. Both estimates bound the range; `both`: two windows.
 */
function leftFor(q, samples) {
  const last = samples[samples.length - 1];
  const rest = q.target - q.value(last);
  if (!(rest > 0)) return { lo: 0, hi: 0, both: true };
  const w = last.a; // active wall time (see Eta.add)
  const span = w - samples[0].a;
  if (span <= 0) return null;
  const W = Math.min(4, span / 2 > 1 ? span / 2 : span);
  const now = rate(q, samples, w - W, w);
  if (!(now > 0)) return null;
  const steady = rest / now;
  const before = span >= 1.5 * W ? rate(q, samples, w - 2 * W, w - W) : NaN;
  // the quantity only started to move (the first bubbles vanish): its rate is rising from 0,
  // so the steady-rate estimate is an upper bound
  if (before === 0) return { lo: steady, hi: steady, both: false, upper: true };
  // one window only: no telling yet whether the rate changes; a wide range
  if (!(before > 0)) return { lo: steady / 2, hi: 2 * steady, both: false };
  const k = Math.log(now / before) / W; // growth of the rate per wall second
  if (Math.abs(k) < 1e-9) return { lo: steady, hi: steady, both: true };
  // the rates are window means (at the windows' middles): the rate at the last frame
  const x = (k * rest) / (now * Math.exp((k * W) / 2));
  if (k > 0) return { lo: Math.log1p(x) / k, hi: steady, both: true };
  const slow = x > -1 ? Math.log1p(x) / k : Infinity; // k < 0: never, if the rate dies first
  return { lo: steady, hi: Math.min(slow, 4 * steady), both: true };
}

export class Eta {
  constructor() {
    this.stage = null;
    this.samples = [];
  }

  /**
   * Set each sample's "active" wall time: an interval in which a G* probe was measured (t*
   * crossed a probe age of the scene) or one far longer than the usual spacing of the frames
   * (the machine busy elsewhere) counts as the usual spacing, so a pause does not read as a
   * slow run.
   */
  activeTime(scene) {
    const s = this.samples;
    const ages = scene?.probes?.gstar?.at_t_star || [];
    const dts = s.slice(1).map((x, i) => x.wall_s - s[i].wall_s).sort((x, y) => x - y);
    const usual = dts.length ? dts[Math.floor(dts.length / 2)] : 0;
    let a = 0;
    s.forEach((x, i) => {
      if (i > 0) {
        const p = s[i - 1], dt = x.wall_s - p.wall_s;
        const probed = ages.some((g) => g > p.t_star && g <= x.t_star);
        a += probed || dt > Math.max(1, 3 * usual) ? Math.min(dt, usual) : dt;
      }
      x.a = a;
    });
  }

  /** A progress frame. A new stage starts a new history. */
  add(frame) {
    if (!frame || !Number.isFinite(frame.wall_s)) return;
    if (frame.stage !== this.stage) {
      this.stage = frame.stage;
      this.samples = [];
    }
    const last = this.samples[this.samples.length - 1];
    if (last && frame.wall_s <= last.wall_s) return;
    this.samples.push({ wall_s: frame.wall_s, a: 0, progress: frame.progress ?? 0, t: frame.t ?? 0,
                        t_star: frame.t_star ?? 0, N: frame.N ?? 0, steps: frame.steps ?? 0 });
    if (this.samples.length > MAX_SAMPLES) {
      // keep the first (the stage's start) and thin the rest
      this.samples = [this.samples[0], ...this.samples.slice(1).filter((_, i) => i % 2 === 1)];
    }
  }

  /**
   * {lo, hi, settled, by, later} (wall seconds left in the running stage, measured at the
   * last frame; `by`: the quantity; `later`: stages after this one), or null before there is
   * a rate to go by.
   */
  estimate(scene) {
    const s = this.samples;
    if (s.length < 2 || this.stage === null) return null;
    this.activeTime(scene);
    const qs = stopQuantities(scene, this.stage, s[0]);
    const followed = qs.filter((q) => !q.fallback);
    let best = null;
    let still = false; // a condition (N) that has not moved yet: the estimate is a bound
    for (const q of followed) {
      const r = leftFor(q, s);
      if (!r) { still = true; continue; }
      if (!best) best = { ...r, by: q.name };
      else {
        if (r.lo < best.lo) { best.lo = r.lo; best.by = q.name; best.upper = r.upper; }
        best.hi = Math.min(best.hi, r.hi);
        best.both = best.both && r.both;
      }
    }
    if (!best) {
      // nothing followed moved yet (N waits for the first bubble to vanish): the fraction
      const r = leftFor(qs[qs.length - 1], s);
      if (r) best = { ...r, by: "progress" };
      still = followed.length > 0;
    }
    if (!best) return null;
    if (best.hi < best.lo) best.hi = best.lo;
    best.bound = still || !!best.upper;
    const elapsed = s[s.length - 1].a - s[0].a;
    best.settled = !still && best.both && s.length >= 4 && elapsed >= 1
      && best.hi <= 1.25 * best.lo + 0.5;
    best.later = Math.max(0, (scene?.stages?.length || 1) - 1 - this.stage);
    return best;
  }
}

/** "~12 s left", "8–15 s left" (not settled), "at most ~40 s left" (a bound), with "then N
 *  more stages" (fmt: seconds → text; sinceLast: seconds since the last frame). */
export function etaText(est, sinceLast, fmt) {
  if (!est) return "estimating time left…";
  const lo = Math.max(0, est.lo - sinceLast), hi = Math.max(0, est.hi - sinceLast);
  let txt;
  if (est.bound) txt = `at most ~${fmt(hi)} left`;
  else if (est.settled || hi - lo < 0.5) txt = `~${fmt((lo + hi) / 2)} left`;
  else txt = `${fmt(lo)}–${fmt(hi)} left`;
  if (est.later) txt += ` in this stage, then ${est.later} more stage${est.later > 1 ? "s" : ""}`;
  return txt;
}
