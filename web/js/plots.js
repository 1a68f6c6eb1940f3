// Live plots (plotly.js) over fixed-size buffers, redrawn at most MAX_FPS times a second.
//
// * Samples (websocket "page" messages) go into a ring of SAMPLE_CAP rows; the scope figure
//   shows the waveform (position, drive voltage) and the friction loop of the last
//   LOOP_CYCLES drive cycles of it.
// * Cycle metrics go into a ring of CYCLE_CAP rows (the "last 30 s / 2 min" windows) and a
//   decimating buffer that spans the whole run in OVERVIEW_CAP rows.
// * Messages only mark the plots dirty; one requestAnimationFrame callback, throttled to
//   MIN_FRAME_MS (<= 20 frames/s), copies the visible window into preallocated arrays (at most
//   DISPLAY_POINTS per trace) and calls Plotly.react on ONE figure per frame: the scope
//   normally, the trend figure at most every TREND_MS (its 30 s window moves by under 2 px in
//   50 ms, and one Plotly.react costs 15-40 ms in a software-rendered browser: two in one
//   frame would make a long task). While rig time runs over FAST_SPEED x faster than the
//   wall clock (a simulated run at --speed max), 5 frames/s and trends every 500 ms.
// * Axis ranges are rounded to "nice" steps, so between frames they rarely change; while they
//   stay, a frame only swaps the traces' data with Plotly.animate (redraw: false: the axes are
//   not rebuilt, half the cost of Plotly.react); a new range goes through Plotly.react.
// * window.__redraws counts the frames drawn, window.__plotStats the draws and ms per figure.
//
// * Slow rows (websocket "page" messages' `slow`: bath temperature, heater duty, ambient; 10 Hz)
//   go into a ring of SLOW_CAP rows and a whole-test decimating buffer; the bath figure shows
//   the fluid temperature with its setpoint and band and the heater duty, over run time (0 =
//   motion start; heating is negative: while heating, 0 = now). It is drawn in the trend
//   figure's turn (at most every TREND_MS, alternating), so the frame budget stays one figure.
//   Film % is drawn on the μ row (right axis, 0-100 %).
//
// renderRunPlots() / renderBathPlot() draw a stored run's cycles and slow series (history view).

import { Decimator, Ring, Scratch } from "./ring.js";

const MAX_FPS = 20;
const MIN_FRAME_MS = 1000 / MAX_FPS;
const SAMPLE_CAP = 4096;
const CYCLE_CAP = 8192;
const OVERVIEW_CAP = 2048;
const DISPLAY_POINTS = 600;
const LOOP_CYCLES = 5;
const TREND_MS = 250;
// While rig time runs more than FAST_SPEED times faster than the wall clock (a simulated rig
// at --speed max), the waveform changes faster than the eye follows: frames every
// FAST_FRAME_MS and trends every FAST_TREND_MS leave the CPU to the simulation.
const FAST_SPEED = 20;
const FAST_FRAME_MS = 200;
const FAST_TREND_MS = 500;
export const BAND = 0.01; // ±1 % amplitude tolerance band

const SLOW_CAP = 8192;

const SAMPLE_COLS = ["t_s", "position_um", "voltage_v", "friction_n"];
const CYCLE_COLS = ["t_s", "amplitude_um", "target_um", "offset_um", "friction_coefficient", "thd", "film_pct"];
const SLOW_COLS = ["t_s", "fluid_temperature_c", "heater_duty", "ambient_temperature_c", "ambient_rh_pct"];

const C = {
  pos: "#1f77b4",
  volt: "#ff7f0e",
  loop: "#9467bd",
  amp: "#1f77b4",
  target: "#444",
  band: "rgba(44,160,44,0.18)",
  offset: "#8c564b",
  mu: "#d62728",
  thd: "#2ca02c",
  film: "#17becf",
  fluid: "#d62728",
  setpoint: "#444",
  tband: "rgba(214,39,40,0.12)",
  duty: "#ff7f0e",
};

const CONFIG_LIVE = { displayModeBar: false, responsive: true, staticPlot: true };
const CONFIG_STATIC = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["toImage"] };
const FONT = { family: "system-ui, sans-serif", size: 11 };

// -- ranges -------------------------------------------------------------------------------

const NICE = [1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10];

/** Smallest "nice" number (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 × 10^k) >= v > 0. */
export function niceCeil(v) {
  if (!(v > 0) || !Number.isFinite(v)) return 1;
  const e = 10 ** Math.floor(Math.log10(v));
  for (const m of NICE) if (m * e >= v * (1 - 1e-12)) return m * e;
  return 10 * e;
}

/** [lo, hi] rounded outwards to a nice step (about a quarter of the span). */
function niceSpan(lo, hi, minSpan) {
  if (!(hi >= lo)) return undefined;
  const span = Math.max(hi - lo, minSpan || Math.abs(hi) * 1e-3, 1e-12);
  const step = niceCeil(span / 4);
  return [Math.floor(lo / step) * step, Math.ceil(hi / step) * step];
}

/** y range of the amplitude row: around the target so the ±1 % band stays readable. */
function amplitudeRange(target, ampMin, ampMax) {
  if (!(target > 0)) return undefined;
  const lo = Math.max(Math.min(ampMin, target * (1 - 2 * BAND)), target * 0.9);
  const hi = Math.min(Math.max(ampMax, target * (1 + 2 * BAND)), target * 1.1);
  return niceSpan(lo, hi);
}

/**
 * Ranges of the four trend rows from the cycles at the steady target (after the ramp), so the
 * start-up transient does not squash the steady values; all cycles when none is steady yet.
 * cols: {amplitude_um, target_um, offset_um, friction_coefficient, thd_pct}, n rows.
 * prev: the ranges drawn last; one is kept while the data fit in it and fill at least a
 * quarter of it, so noise at a step boundary does not rebuild the axes every frame.
 */
function trendRanges(cols, n, prev = {}) {
  const target = n ? cols.target_um[n - 1] : 0;
  const steady = (k) => Math.abs(cols.target_um[k] - target) <= 1e-9 * Math.max(Math.abs(target), 1);
  let count = 0;
  for (let k = 0; k < n; k += 1) if (steady(k)) count += 1;
  const use = count >= 2 ? steady : () => true;
  const names = ["amplitude_um", "offset_um", "friction_coefficient", "thd_pct"];
  const mm = Object.fromEntries(names.map((name) => [name, [Infinity, -Infinity]]));
  for (let k = 0; k < n; k += 1) {
    if (!use(k)) continue;
    for (const name of names) {
      const v = cols[name][k];
      if (v < mm[name][0]) mm[name][0] = v;
      if (v > mm[name][1]) mm[name][1] = v;
    }
  }
  const keep = (old, [lo, hi], make) => {
    if (old && lo >= old[0] && hi <= old[1] && hi - lo >= 0.25 * (old[1] - old[0])) return old;
    const next = make(lo, hi);
    return old && next && next[0] === old[0] && next[1] === old[1] ? old : next;
  };
  const fromZero = (lo, hi) => (hi >= 0 ? [0, niceCeil(hi * 1.05 || 1)] : undefined);
  return {
    amplitude: keep(prev.amplitude, mm.amplitude_um, (lo, hi) => amplitudeRange(target, lo, hi)),
    offset: keep(prev.offset, mm.offset_um, (lo, hi) => niceSpan(lo, hi, 0.01)),
    mu: keep(prev.mu, [0, mm.friction_coefficient[1]], fromZero),
    thd: keep(prev.thd, [0, mm.thd_pct[1]], fromZero),
  };
}

// -- layouts ------------------------------------------------------------------------------

function baseLayout(extra) {
  return {
    margin: { l: 56, r: 16, t: 12, b: 36 },
    font: FONT,
    paper_bgcolor: "#fff",
    plot_bgcolor: "#fbfbfd",
    showlegend: false,
    hovermode: false,
    dragmode: false,
    ...extra,
  };
}

const axis = (text, extra) => ({ title: { text, font: FONT }, zeroline: false, automargin: false, ...extra });

/** The four-row trend figure (amplitude + band, offset, μ, THD) over run time. */
function trendLayout(extra = {}) {
  return baseLayout({
    height: 500,
    xaxis: axis("run time (s)", { anchor: "y4" }),
    yaxis: axis("amplitude (µm)", { domain: [0.58, 1] }),
    yaxis2: axis("offset (µm)", { domain: [0.4, 0.54] }),
    yaxis3: axis("μ", { domain: [0.21, 0.36] }),
    yaxis4: axis("THD (%)", { domain: [0, 0.17] }),
    yaxis5: axis("film (%)", { overlaying: "y3", side: "right", range: [0, 105], tickmode: "array", tickvals: [0, 50, 100], showgrid: false, anchor: "x" }),
    margin: { l: 56, r: 48, t: 12, b: 36 },
    ...extra,
  });
}

function withRanges(layout, r) {
  const put = (name, range) => (range ? { ...layout[name], range } : layout[name]);
  return { ...layout, yaxis: put("yaxis", r.amplitude), yaxis2: put("yaxis2", r.offset), yaxis3: put("yaxis3", r.mu), yaxis4: put("yaxis4", r.thd) };
}

function trendTraces(t, amp, target, lo, hi, offset, mu, thd, film) {
  const line = (x, y, color, yaxis, extra = {}) => ({ type: "scatter", mode: "lines", x, y, yaxis, line: { color, width: 1.5 }, ...extra });
  return [
    line(t, lo, C.band, "y", { line: { width: 0 }, hoverinfo: "skip", name: "-1 %" }),
    line(t, hi, C.band, "y", { line: { width: 0 }, fill: "tonexty", fillcolor: C.band, hoverinfo: "skip", name: "+1 %" }),
    line(t, target, C.target, "y", { line: { color: C.target, width: 1, dash: "dash" }, name: "target" }),
    line(t, amp, C.amp, "y", { name: "amplitude" }),
    line(t, offset, C.offset, "y2", { name: "offset" }),
    line(t, mu, C.mu, "y3", { name: "μ" }),
    line(t, thd, C.thd, "y4", { name: "THD" }),
    line(t, film || [], C.film, "y5", { name: "film %", line: { color: C.film, width: 1 } }),
  ];
}

/** The bath figure: fluid temperature with setpoint ± band (left), heater duty (right). */
function bathLayout(extra = {}) {
  return baseLayout({
    height: 220,
    margin: { l: 56, r: 48, t: 10, b: 36 },
    xaxis: axis("run time (s, 0 = motion start)", {}),
    yaxis: axis("fluid (°C)", {}),
    yaxis2: axis("heater duty (%)", { overlaying: "y", side: "right", range: [0, 105], tickmode: "array", tickvals: [0, 25, 50, 75, 100], showgrid: false }),
    ...extra,
  });
}

function bathTraces(t, fluid, lo, hi, setpoint, duty, ambient) {
  const line = (y, color, extra = {}) => ({ type: "scatter", mode: "lines", x: t, y, line: { color, width: 1.5 }, ...extra });
  return [
    line(lo, C.tband, { line: { width: 0 }, hoverinfo: "skip", name: "band -" }),
    line(hi, C.tband, { line: { width: 0 }, fill: "tonexty", fillcolor: C.tband, hoverinfo: "skip", name: "band +" }),
    line(setpoint, C.setpoint, { line: { color: C.setpoint, width: 1, dash: "dash" }, name: "setpoint" }),
    line(fluid, C.fluid, { name: "fluid" }),
    line(ambient, "#7f7f7f", { line: { color: "#7f7f7f", width: 1, dash: "dot" }, name: "ambient" }),
    line(duty, C.duty, { yaxis: "y2", line: { color: C.duty, width: 1 }, name: "heater duty" }),
  ];
}

/** y range of the bath row: the data, the setpoint band and the lab air, in nice steps. */
function bathRange(lo, hi, setpoint, band) {
  if (setpoint !== null) {
    lo = Math.min(lo, setpoint - 2 * band);
    hi = Math.max(hi, setpoint + 2 * band);
  }
  return Number.isFinite(lo) && Number.isFinite(hi) ? niceSpan(lo, hi, 2) : undefined;
}

function scopeTraces(t, position, voltage, friction) {
  return [
    { type: "scatter", mode: "lines", x: t, y: position, line: { color: C.pos, width: 1.5 }, name: "position (µm, left axis)" },
    { type: "scatter", mode: "lines", x: t, y: voltage, yaxis: "y2", line: { color: C.volt, width: 1 }, name: "drive voltage (V, right axis)" },
    { type: "scatter", mode: "lines", x: position, y: friction, xaxis: "x2", yaxis: "y3", line: { color: C.loop, width: 1.2 }, name: "friction loop: friction vs position" },
  ];
}

/** The scope: waveform (+ drive voltage) on the left, friction loop on the right; a legend
 * above both names each trace and its axis. */
function scopeLayout(revision, windowMs, lim, vlim, flim) {
  return baseLayout({
    height: 260,
    datarevision: revision,
    margin: { l: 56, r: 16, t: 26, b: 36 },
    showlegend: true,
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1, yanchor: "bottom", font: FONT, itemclick: false, itemdoubleclick: false },
    xaxis: axis("time (ms, 0 = now)", { domain: [0, 0.55], range: windowMs ? [-windowMs, 0] : undefined, anchor: "y" }),
    yaxis: axis("position (µm)", { range: lim ? [-lim, lim] : undefined, anchor: "x", zeroline: true }),
    yaxis2: axis("voltage (V)", { overlaying: "y", side: "right", anchor: "x", showgrid: false, range: vlim ? [-vlim, vlim] : undefined }),
    xaxis2: axis("position (µm)", { domain: [0.68, 1], range: lim ? [-lim, lim] : undefined, anchor: "y3", zeroline: true }),
    yaxis3: axis("friction (N)", { anchor: "x2", range: flim ? [-flim, flim] : undefined, zeroline: true }),
  });
}

// -- live plots ---------------------------------------------------------------------------

const SWAP = { transition: { duration: 0 }, frame: { duration: 0, redraw: false }, mode: "immediate" };

/** One live figure: Plotly.react when its layout key changes, else a data-only swap. */
class Figure {
  constructor(div, traces, layout) {
    this.div = div;
    this.key = null;
    this.swaps = 0;
    this.reacts = 0;
    window.Plotly.newPlot(div, traces, layout, CONFIG_LIVE);
  }

  draw(traces, layout, key) {
    const P = window.Plotly;
    if (key === this.key) {
      this.swaps += 1;
      P.animate(this.div, { data: traces.map((t) => ({ x: t.x, y: t.y })), traces: traces.map((_, i) => i) }, SWAP);
      return;
    }
    this.key = key;
    this.reacts += 1;
    P.react(this.div, traces, layout, CONFIG_LIVE);
  }
}

export class LivePlots {
  constructor({ scope, trends, bath, rate, trendTitle }) {
    this.divs = { scope, trends, bath };
    this.rateEl = rate;
    this.trendTitle = trendTitle;
    this.samples = new Ring(SAMPLE_CAP, SAMPLE_COLS);
    this.cycles = new Ring(CYCLE_CAP, CYCLE_COLS);
    this.overview = new Decimator(OVERVIEW_CAP, CYCLE_COLS);
    this.sOut = new Scratch(SAMPLE_CAP, ["rel_ms", "position_um", "voltage_v", "friction_n"]);
    this.cOut = new Scratch(DISPLAY_POINTS + 1, [...CYCLE_COLS, "lo", "hi", "thd_pct"]);
    this.slow = new Ring(SLOW_CAP, SLOW_COLS);
    this.slowAll = new Decimator(OVERVIEW_CAP, SLOW_COLS);
    this.bOut = new Scratch(DISPLAY_POINTS + 1, [...SLOW_COLS, "x", "lo", "hi", "set", "duty_pct"]);
    this.setpoint = null; // bath setpoint, °C (null: heater off)
    this.band = 2;
    this.tMotion = null; // rig time of the current run's motion start, s
    this.latestSlow = null; // the newest slow row {t_s, fluid_temperature_c, ...}
    this.bathTurn = false;
    this.window = "30";
    this.frequency = 50;
    this.target = 0;
    this.runId = null;
    this.hidden = false;
    this.dirty = { samples: false, cycles: false, slow: false };
    this.pending = false;
    this.lastFrame = 0;
    this.lastTrends = 0;
    this.fast = false; // rig time runs faster than FAST_SPEED x the wall clock
    this.pace = null; // {t: rig time s, at: performance.now() ms} a second or more ago
    this.revision = 0;
    this.frames = 0;
    this.rateSince = performance.now();
    this.onFrame = null; // called after each drawn frame (readouts)
    window.__redraws = 0;
    window.__drawMsTotal = 0;
    window.__plotStats = { scope: [0, 0], trends: [0, 0], bath: [0, 0] }; // [draws, ms]
    this.ready = typeof window.Plotly !== "undefined";
    if (this.ready) {
      const none = [];
      this.figs = {
        scope: new Figure(scope, scopeTraces(none, none, none, none), scopeLayout(0)),
        trends: new Figure(trends, trendTraces(none, none, none, none, none, none, none, none, none), trendLayout()),
      };
      if (bath) this.figs.bath = new Figure(bath, bathTraces(none, none, none, none, none, none, none), bathLayout());
      window.__figures = this.figs;
    }
  }

  /** The live tab shown or hidden: nothing is drawn while hidden; the buffers keep filling. */
  setVisible(visible) {
    this.hidden = !visible;
    if (visible) {
      this.dirty.samples = this.dirty.cycles = this.dirty.slow = true;
      this.lastTrends = 0;
      this.schedule();
    }
  }

  setWindow(value) {
    this.window = value;
    this.trendRanges = null;
    this.dirty.cycles = this.dirty.slow = true;
    this.lastTrends = 0;
    this.schedule();
  }

  /** A new run (or none): the cycle buffers start over; the sample ring runs on. */
  setRun(run) {
    const id = run ? run.run_id : null;
    if (run && run.spec) {
      this.frequency = run.spec.frequency_hz || this.frequency;
      this.target = run.spec.amplitude_um || 0;
      const sp = run.spec.fluid_temperature_c;
      this.setpoint = typeof sp === "number" ? sp : null;
      this.band = run.spec.temperature_band_c || 2;
    }
    if (id && id !== this.runId) {
      this.cycles.clear();
      this.overview.clear();
      this.slow.clear();
      this.slowAll.clear();
      this.tMotion = null;
      this.trendRanges = null;
      this.dirty.cycles = this.dirty.slow = true;
      this.schedule();
    }
    if (id) this.runId = id;
  }

  onPage(page) {
    const cols = page.columns;
    const n = cols && cols.t_s ? cols.t_s.length : 0;
    if (!n) return;
    // rig time restarts with the rig (server restart): start the ring over
    if (this.samples.length && cols.t_s[0] < this.samples.last("t_s")) this.samples.clear();
    this.samples.pushColumns(cols, n);
    this.dirty.samples = true;
    this.notePace(cols.t_s[n - 1]);
    if (typeof page.t_motion_s === "number") this.tMotion = page.t_motion_s;
    this.onSlow(page.slow);
    this.schedule();
  }

  /** Rig time against the wall clock over the last second or more: sets ``fast``. */
  notePace(t) {
    const now = performance.now();
    const p = this.pace;
    if (p === null || t < p.t) {
      this.pace = { t, at: now };
      return;
    }
    if (now - p.at < 1000) return;
    this.fast = ((t - p.t) * 1000) / (now - p.at) > FAST_SPEED;
    this.pace = { t, at: now };
  }

  /** Slow rows of a page (columnar, rig time); ignored when absent. */
  onSlow(slow) {
    const n = slow && slow.t_s ? slow.t_s.length : 0;
    if (!n) return;
    if (this.slow.length && slow.t_s[0] < this.slow.last("t_s")) {
      this.slow.clear();
      this.slowAll.clear();
    }
    const row = {};
    for (let k = 0; k < n; k += 1) {
      for (const name of SLOW_COLS) row[name] = slow[name] && slow[name][k] !== null ? slow[name][k] : NaN;
      this.slow.push(row);
      this.slowAll.push(row);
    }
    this.latestSlow = { ...row };
    this.dirty.slow = true;
  }

  /** Run time (s, 0 = motion start) of rig time t; before motion starts 0 = the newest row. */
  runTime(t) {
    if (this.tMotion !== null) return t - this.tMotion;
    return t - (this.slow.length ? this.slow.last("t_s") : t);
  }

  onCycle(msg) {
    if (msg.run_id && msg.run_id !== this.runId) this.setRun({ run_id: msg.run_id });
    const m = { ...msg.metrics };
    for (const name of CYCLE_COLS) if (m[name] === null || m[name] === undefined) m[name] = NaN; // not measured
    if (this.cycles.length && m.t_s < this.cycles.last("t_s")) {
      this.cycles.clear();
      this.overview.clear();
    }
    this.cycles.push(m);
    this.overview.push(m);
    this.dirty.cycles = true;
    this.schedule();
  }

  /** Ask for an animation frame; frames are drawn only every MIN_FRAME_MS (vsync aligned). */
  schedule() {
    if (this.pending || !this.ready) return;
    this.pending = true;
    requestAnimationFrame(() => this.frame());
  }

  /** One figure per frame: the trends when due, else the scope. */
  frame() {
    this.pending = false;
    if (this.hidden || (!this.dirty.samples && !this.dirty.cycles && !this.dirty.slow)) return;
    const t0 = performance.now();
    // a frame is due once MIN_FRAME_MS have passed (less a few ms, so that on a 60 Hz display
    // every third vsync qualifies: 20 frames/s, not 15)
    const due = t0 - this.lastFrame >= (this.fast ? FAST_FRAME_MS : MIN_FRAME_MS) - 5;
    const slowTurn = due && t0 - this.lastTrends >= (this.fast ? FAST_TREND_MS : TREND_MS);
    const bathDue = slowTurn && this.dirty.slow && this.figs.bath && (this.bathTurn || !this.dirty.cycles);
    const trendsDue = slowTurn && this.dirty.cycles && !bathDue;
    if (bathDue) {
      this.dirty.slow = false;
      this.bathTurn = false;
      this.lastTrends = t0;
      this.timed("bath", () => this.drawBath());
    } else if (trendsDue) {
      this.dirty.cycles = false;
      this.bathTurn = true;
      this.lastTrends = t0;
      this.timed("trends", () => this.drawTrends());
    } else if (due && this.dirty.samples) {
      this.dirty.samples = false;
      this.timed("scope", () => this.drawScope());
    } else {
      this.schedule();
      return;
    }
    this.lastFrame = t0;
    if (this.onFrame) this.onFrame();
    const t1 = performance.now();
    window.__redraws += 1;
    window.__drawMsTotal += t1 - t0;
    this.frames += 1;
    if (t1 - this.rateSince >= 1000) {
      if (this.rateEl) this.rateEl.textContent = `${((this.frames * 1000) / (t1 - this.rateSince)).toFixed(0)} redraws/s`;
      this.frames = 0;
      this.rateSince = t1;
    }
    if (this.dirty.samples || this.dirty.cycles || this.dirty.slow) this.schedule();
  }

  timed(name, fn) {
    const t0 = performance.now();
    fn();
    const st = window.__plotStats[name];
    st[0] += 1;
    st[1] += performance.now() - t0;
  }

  drawScope() {
    const s = this.samples;
    if (!s.length) return;
    const tEnd = s.last("t_s");
    const span = LOOP_CYCLES / Math.max(this.frequency, 1);
    const from = s.lowerBound("t_s", tEnd - span);
    const n = this.sOut.fill(s, from, s.length, 1, ["position_um", "voltage_v", "friction_n"], null);
    const out = this.sOut.out;
    let peak = 0;
    let vpeak = 0;
    let fpeak = 0;
    for (let k = 0; k < n; k += 1) {
      out.rel_ms[k] = (s.at("t_s", from + k) - tEnd) * 1000; // 0 = newest sample
      peak = Math.max(peak, Math.abs(out.position_um[k]));
      vpeak = Math.max(vpeak, Math.abs(out.voltage_v[k]));
      fpeak = Math.max(fpeak, Math.abs(out.friction_n[k]));
    }
    const lim = niceCeil(Math.max(peak, this.target, 1) * 1.1);
    const vlim = niceCeil(Math.max(vpeak, 0.1) * 1.1);
    const flim = niceCeil(Math.max(fpeak, 0.01) * 1.1);
    const v = (name) => this.sOut.view(name, n);
    this.revision += 1;
    this.figs.scope.draw(
      scopeTraces(v("rel_ms"), v("position_um"), v("voltage_v"), v("friction_n")),
      scopeLayout(this.revision, span * 1000, lim, vlim, flim),
      `${span}|${lim}|${vlim}|${flim}`,
    );
  }

  /** The rows a plot shows: of `live` (its last `window` s), or of `whole` for the whole run;
   *  the buffer, [from, to) and the stride that keeps DISPLAY_POINTS. */
  windowRows(live, whole) {
    const buf = this.window === "all" ? whole : live;
    const to = buf.length;
    const from =
      this.window === "all" || !to ? 0 : buf.lowerBound("t_s", buf.last("t_s") - Number(this.window));
    return { buf, from, to, step: Math.max(1, Math.ceil((to - from) / DISPLAY_POINTS)) };
  }

  drawTrends() {
    const { buf, from, to, step } = this.windowRows(this.cycles, this.overview);
    const out = this.cOut.out;
    const n = this.cOut.fill(buf, from, to, step, CYCLE_COLS, null);
    for (let k = 0; k < n; k += 1) {
      out.lo[k] = out.target_um[k] * (1 - BAND);
      out.hi[k] = out.target_um[k] * (1 + BAND);
      out.thd_pct[k] = out.thd[k] * 100;
    }
    const v = (name) => this.cOut.view(name, n);
    this.revision += 1;
    if (this.trendTitle) {
      const what = this.window === "all" ? "whole run" : `last ${this.window} s`;
      const text = `amplitude vs target (±1 % band), offset, μ and film %, THD: ${what}`;
      if (this.trendTitle.textContent !== text) this.trendTitle.textContent = text;
    }
    // x range: the window, its left edge moved in steps of 1/10 of it (whole run: nice span)
    const t1 = n ? out.t_s[n - 1] : 0;
    let xr;
    if (this.window === "all") {
      xr = [0, niceCeil(Math.max(t1 * 1.05, 1))];
    } else {
      const width = Number(this.window);
      const stepW = width / 10;
      const left = Math.max(0, Math.ceil((t1 - width) / stepW) * stepW);
      xr = [left, left + width + stepW];
    }
    const ranges = trendRanges(out, n, this.trendRanges || {});
    this.trendRanges = ranges;
    this.figs.trends.draw(
      trendTraces(v("t_s"), v("amplitude_um"), v("target_um"), v("lo"), v("hi"), v("offset_um"), v("friction_coefficient"), v("thd_pct"), v("film_pct")),
      withRanges(trendLayout({ datarevision: this.revision, xaxis: { ...trendLayout().xaxis, range: xr } }), ranges),
      JSON.stringify([xr, ranges]),
    );
  }

  drawBath() {
    const { buf, from, to, step } = this.windowRows(this.slow, this.slowAll);
    const n = this.bOut.fill(buf, from, to, step, SLOW_COLS, null);
    const out = this.bOut.out;
    const sp = this.setpoint;
    let lo = Infinity;
    let hi = -Infinity;
    for (let k = 0; k < n; k += 1) {
      out.x[k] = this.runTime(out.t_s[k]);
      out.set[k] = sp === null ? NaN : sp;
      out.lo[k] = sp === null ? NaN : sp - this.band;
      out.hi[k] = sp === null ? NaN : sp + this.band;
      out.duty_pct[k] = out.heater_duty[k] * 100;
      for (const v of [out.fluid_temperature_c[k], out.ambient_temperature_c[k]]) {
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    const yr = bathRange(lo, hi, sp, this.band);
    const x0 = n ? out.x[0] : 0;
    const x1 = n ? out.x[n - 1] : 1;
    const stepX = niceCeil(Math.max(x1 - x0, 1) / 8);
    const xr = [Math.floor(x0 / stepX) * stepX, Math.ceil(x1 / stepX) * stepX + stepX];
    const v = (name) => this.bOut.view(name, n);
    this.revision += 1;
    const layout = bathLayout({ datarevision: this.revision });
    const xTitle = this.tMotion === null ? "time (s, 0 = now: motion not started)" : "run time (s, 0 = motion start)";
    layout.xaxis = { ...layout.xaxis, range: xr, title: { text: xTitle, font: FONT } };
    if (yr) layout.yaxis = { ...layout.yaxis, range: yr };
    this.figs.bath.draw(
      bathTraces(v("x"), v("fluid_temperature_c"), v("lo"), v("hi"), v("set"), v("duty_pct"), v("ambient_temperature_c")),
      layout,
      JSON.stringify([xr, yr, xTitle]),
    );
  }
}

// -- stored runs --------------------------------------------------------------------------

/** Plots of a stored run (history): columns {t_s: [...], amplitude_um: [...], ...}. */
export function renderRunPlots(div, cols, title) {
  const P = window.Plotly;
  if (!P) return;
  const t = cols.t_s || [];
  const step = Math.max(1, Math.ceil(t.length / 4000));
  const pick = (name, fn) => {
    const src = cols[name] || [];
    const out = [];
    for (let k = 0; k < src.length; k += step) out.push(fn ? fn(src[k]) : src[k]);
    return out;
  };
  const c = {
    t_s: pick("t_s"),
    amplitude_um: pick("amplitude_um"),
    target_um: pick("target_um"),
    offset_um: pick("offset_um"),
    friction_coefficient: pick("friction_coefficient"),
    thd_pct: pick("thd", (x) => x * 100),
    film_pct: pick("film_pct"),
  };
  const text = `${title || "stored cycles"}${step > 1 ? ` (every ${step}th cycle shown)` : ""}`;
  const layout = trendLayout({
    hovermode: "x",
    dragmode: "zoom",
    margin: { l: 56, r: 48, t: 30, b: 36 },
    title: { text, font: { size: 12 }, x: 0.01, xanchor: "left" },
  });
  P.react(
    div,
    trendTraces(
      c.t_s,
      c.amplitude_um,
      c.target_um,
      c.target_um.map((x) => x * (1 - BAND)),
      c.target_um.map((x) => x * (1 + BAND)),
      c.offset_um,
      c.friction_coefficient,
      c.thd_pct,
      c.film_pct,
    ),
    withRanges(layout, trendRanges(c, c.t_s.length)),
    CONFIG_STATIC,
  );
}

/** The bath plot of a stored run: slow columns {t_s (run time), fluid_temperature_c, ...}. */
export function renderBathPlot(div, cols, spec, title) {
  const P = window.Plotly;
  if (!P) return;
  const t = cols.t_s || [];
  const sp = typeof spec.fluid_temperature_c === "number" ? spec.fluid_temperature_c : null;
  const band = spec.temperature_band_c || 2;
  const nan = (a) => (a || []).map((v) => (v === null ? NaN : v));
  const fluid = nan(cols.fluid_temperature_c);
  const ambient = nan(cols.ambient_temperature_c);
  const finite = [...fluid, ...ambient].filter(Number.isFinite);
  const yr = bathRange(Math.min(...finite), Math.max(...finite), sp, band);
  const layout = bathLayout({
    hovermode: "x",
    dragmode: "zoom",
    margin: { l: 56, r: 48, t: 30, b: 36 },
    title: { text: title, font: { size: 12 }, x: 0.01, xanchor: "left" },
  });
  if (yr) layout.yaxis = { ...layout.yaxis, range: yr };
  const flat = (v) => t.map(() => (sp === null ? NaN : v));
  P.react(
    div,
    bathTraces(t, fluid, flat(sp - band), flat(sp + band), flat(sp), nan(cols.heater_duty).map((d) => d * 100), ambient),
    layout,
    CONFIG_STATIC,
  );
}
