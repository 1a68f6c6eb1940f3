// Run history: the run log (GET /api/runs, newest first, limit/offset and filters), download
// links for both CSVs, and a per-run view plotted from the stored cycles
// (GET /api/runs/{id}/cycles) with the run's scar result (entry form for the operator) and its
// recipe conformance (results.js). A server without the run log answers 404: the panel then
// says "run log not available" and stays empty.

import { api, runLinks } from "./api.js";
import { controllerText, duration, el, num, plainText, reasonText, unitOf, when, withUnit, words } from "./format.js";
import { renderBathPlot, renderRunPlots } from "./plots.js";
import { conformanceCell, renderRunResults, resultCell } from "./results.js";
import { controlBlock, summaryBlock } from "./summary.js";
import { installCompareLink, pickBox } from "./compare-pick.js";

/** The Parquet download beside a CSV link (same run, same options). */
const asParquet = (href) => href.replace(".csv", ".parquet");

const PAGE = 20;
const $ = (id) => document.getElementById(id);

/** Accept the few shapes a run row can come in (run_id or id, outcome or state, ...). */
function normalise(r) {
  let spec = r.spec;
  if (!spec && typeof r.spec_json === "string") {
    try {
      spec = JSON.parse(r.spec_json);
    } catch {
      spec = {};
    }
  }
  spec = spec || {};
  const summary = r.summary || {};
  return {
    id: r.run_id || r.id,
    outcome: r.outcome || r.state || "",
    reason: r.reason || "",
    started: r.started_at,
    controller: r.controller || spec.controller || "",
    frequency: r.frequency_hz !== undefined ? r.frequency_hz : spec.frequency_hz,
    amplitude: r.amplitude_um !== undefined ? r.amplitude_um : spec.amplitude_um,
    load: r.normal_force_n !== undefined ? r.normal_force_n : spec.normal_force_n,
    elapsed: r.elapsed_s !== undefined ? r.elapsed_s : summary.elapsed_s,
    duration: r.duration_s !== undefined ? r.duration_s : spec.duration_s,
    live: Boolean(r.live),
    operator: r.operator !== undefined ? r.operator : spec.operator || "",
    sample: r.sample_label !== undefined ? r.sample_label : spec.sample_label || "",
    spec,
    summary,
    result: r.result || null,
    conformance: r.conformance || null,
    raw: r,
  };
}

function listOf(data) {
  if (Array.isArray(data)) return { rows: data, total: null };
  if (data && typeof data === "object") {
    const rows = data.runs || data.items || data.results || [];
    return { rows, total: data.total !== undefined ? data.total : data.count !== undefined ? data.count : null };
  }
  return { rows: [], total: null };
}

function unixOf(localValue) {
  if (!localValue) return null;
  const t = new Date(localValue).getTime();
  return Number.isNaN(t) ? null : t / 1000;
}

export class HistoryPanel {
  constructor() {
    this.form = $("history-filters");
    this.body = document.querySelector("#history-table tbody");
    this.message = $("history-message");
    installCompareLink(this.message);
    this.offset = 0;
    this.available = null;
    this.loading = false;
    this.again = false;
    this.operator = false;
    this.shown = null; // the run shown in the per-run view (GET /api/runs/{id})
    this.showSeq = 0;
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.offset = 0;
      this.refresh();
    });
    this.form.elements.decimate.addEventListener("change", () => this.refresh());
    $("history-prev").addEventListener("click", () => {
      this.offset = Math.max(0, this.offset - PAGE);
      this.refresh();
    });
    $("history-next").addEventListener("click", () => {
      this.offset += PAGE;
      this.refresh();
    });
    $("run-view-close").addEventListener("click", () => ($("run-view").hidden = true));
  }

  query() {
    const f = this.form.elements;
    const q = { limit: String(PAGE), offset: String(this.offset) };
    if (f.outcome.value) q.outcome = f.outcome.value;
    if (f.operator.value.trim()) q.operator = f.operator.value.trim();
    if (f.sample.value.trim()) q.sample = f.sample.value.trim();
    const since = unixOf(f.since.value);
    const until = unixOf(f.until.value);
    if (since !== null) q.since = String(since);
    if (until !== null) q.until = String(until);
    return q;
  }

  async refresh() {
    if (this.loading) {
      this.again = true; // once more when this one is back (a run ended, a result was saved)
      return;
    }
    this.loading = true;
    try {
      do {
        this.again = false;
        await this.load();
      } while (this.again);
    } finally {
      this.loading = false;
    }
  }

  /** Role: the result entry form is the operator's. */
  setOperator(op) {
    if (op === this.operator) return;
    this.operator = op;
    if (this.shown && !$("run-view").hidden) this.renderResults(this.shown);
  }

  renderResults(run) {
    renderRunResults($("run-view-results"), run, {
      operator: this.operator,
      onSaved: (record) => {
        run.result = record;
        this.refresh();
      },
    });
  }

  async load() {
    const res = await api.runs(this.query());
    const panel = this.form.closest("section");
    if (res.status === 404) {
      this.available = false;
      panel.dataset.runLog = "unavailable";
      this.message.textContent = "Run log not available: this server has no /api/runs yet. Live operation works; past runs cannot be browsed.";
      this.body.replaceChildren();
      $("history-prev").disabled = $("history-next").disabled = true;
      return;
    }
    if (!res.ok) {
      panel.dataset.runLog = "error";
      this.message.textContent = `run log: ${res.message}`;
      return;
    }
    this.available = true;
    panel.dataset.runLog = "available";
    const { rows, total } = listOf(res.data);
    const decimate = this.form.elements.decimate.value;
    this.body.replaceChildren(...rows.map((r) => this.row(normalise(r), decimate)));
    const last = this.offset + rows.length;
    this.message.textContent = rows.length
      ? `runs ${this.offset + 1}–${last}${total !== null ? ` of ${total}` : ""}`
      : "no run matches";
    $("history-page").textContent = rows.length ? `${this.offset + 1}–${last}` : "";
    $("history-prev").disabled = this.offset === 0;
    $("history-next").disabled = total !== null ? last >= total : rows.length < PAGE;
  }

  row(r, decimate) {
    const setPoint = [withUnit(r.frequency, "Hz"), withUnit(r.amplitude, "µm"), r.load !== undefined ? withUnit(r.load, "N") : null]
      .filter(Boolean)
      .join(" / ");
    return el(
      "tr",
      { dataset: { runId: r.id, outcome: r.outcome } },
      el("td", { text: when(r.started) }),
      el("td", { class: "mono small", text: r.id }),
      el("td", {}, el("span", { class: `outcome outcome-${r.outcome}`, text: r.live ? `${r.outcome} (recording)` : r.outcome, title: reasonText(r.reason, r.raw.values) })),
      el("td", { text: controllerText(r.controller) }),
      el("td", { text: setPoint }),
      el("td", { text: `${duration(r.elapsed)}${r.duration ? ` / ${duration(r.duration)}` : ""}` }),
      el("td", { text: r.operator }),
      el("td", { text: r.sample }),
      el("td", { class: "conformance-cell" }, conformanceCell(r.conformance)),
      el("td", { class: "result-col" }, resultCell(r.result)),
      el(
        "td",
        { class: "downloads" },
        el("a", { href: runLinks.cyclesCsv(r.id), download: "", class: "csv-cycles", text: "cycles.csv" }),
        " ",
        el("a", { href: runLinks.samplesCsv(r.id, decimate), download: "", class: "csv-samples", text: decimate === "1" ? "samples.csv" : `samples.csv (1:${decimate})` }),
        " ",
        el("a", { href: asParquet(runLinks.cyclesCsv(r.id)), download: "", class: "parquet-cycles", text: "cycles.parquet" }),
        " ",
        el("a", { href: asParquet(runLinks.samplesCsv(r.id, decimate)), download: "", class: "parquet-samples", text: decimate === "1" ? "samples.parquet" : `samples.parquet (1:${decimate})` }),
        " ",
        el("a", { href: runLinks.slowCsv(r.id), download: "", class: "csv-slow", text: "slow.csv" }),
        " ",
        el("a", { href: runLinks.report(r.id), target: "_blank", class: "report-html", text: "report" }),
        " ",
        el("a", { href: runLinks.reportPdf(r.id), target: "_blank", class: "report-pdf", text: "report.pdf" }),
      ),
      el("td", {}, el("button", { type: "button", class: "small view-run", text: "view", onclick: () => this.show(r.id) }), " ", pickBox(r.id)),
    );
  }

  async show(id) {
    const view = $("run-view");
    view.hidden = false;
    view.dataset.runId = id;
    $("run-view-id").textContent = id;
    $("run-view-report").href = runLinks.report(id);
    $("run-view-report-pdf").href = runLinks.reportPdf(id);
    const summaryBox = $("run-view-summary");
    summaryBox.textContent = "loading…";
    $("run-view-results").replaceChildren();
    this.shown = null;
    const seq = ++this.showSeq;
    const [detail, cycles, slow] = await Promise.all([api.run(id), api.runCycles(id), api.runSlow(id)]);
    if (seq !== this.showSeq) return; // another run was asked for meanwhile
    if (!detail.ok) {
      summaryBox.textContent = `run: ${detail.message}`;
      return;
    }
    this.shown = detail.data;
    this.renderResults(detail.data);
    const r = normalise(detail.data.run || detail.data);
    const summary = detail.data.summary || r.summary || {};
    const spec = detail.data.spec || r.spec;
    summaryBox.replaceChildren(
      el("p", {}, el("span", { class: `outcome outcome-${r.outcome}`, text: r.outcome }), ` ${reasonText(r.reason, r.raw.values)}`, ` · started ${when(r.started)}`),
      keyValues("set point", {
        controller: controllerText(spec.controller),
        frequency_hz: spec.frequency_hz,
        amplitude_um: spec.amplitude_um,
        normal_force_n: spec.normal_force_n,
        duration_s: spec.duration_s,
        recipe: spec.recipe,
        operator: spec.operator,
        sample_label: spec.sample_label,
      }),
      el("section", { class: "run-view-end" }, el("h3", { text: "End-of-test summary" }), summaryBlock(summary, "run-view-end-summary")),
      controlBlock(summary, "run-view-control"),
      el(
        "p",
        {},
        el("a", { href: runLinks.cyclesCsv(id), download: "", text: "cycles.csv" }),
        " · ",
        el("a", { href: runLinks.samplesCsv(id, this.form.elements.decimate.value), download: "", text: "samples.csv" }),
        " · ",
        el("a", { href: runLinks.slowCsv(id), download: "", text: "slow.csv" }),
      ),
    );
    const bathDiv = $("run-view-bath");
    const slowCols = slow.ok && slow.data ? slow.data.columns : null;
    if (slowCols && (slowCols.t_s || []).length) {
      bathDiv.hidden = false;
      if (!bathDiv.classList.contains("js-plotly-plot")) bathDiv.textContent = "";
      const sp = typeof spec.fluid_temperature_c === "number" ? `setpoint ${spec.fluid_temperature_c} ± ${spec.temperature_band_c || 2} °C` : "heater off";
      renderBathPlot(bathDiv, slowCols, spec, `bath of ${id}: fluid temperature (${sp}), heater duty, lab air; ${slowCols.t_s.length} rows${slow.data.stride > 1 ? `, every ${slow.data.stride}th` : ""}`);
      bathDiv.dataset.points = String(slowCols.t_s.length);
    } else {
      if (window.Plotly) window.Plotly.purge(bathDiv);
      bathDiv.hidden = true;
      bathDiv.dataset.points = "0";
    }
    const events = detail.data.events || [];
    $("run-view-events").replaceChildren(
      ...events.slice(-500).map((e) => {
        const d = e.data || e;
        const what = d.type === "state" ? `${d.previous} → ${d.state}` : d.type === "centring" ? centringText(d.values || {}) : eventText(d, e);
        const why = d.reason ? ` (${reasonText(d.reason, d.values)})` : "";
        return el("li", { text: `${when(e.at || d.at)}  ${what}${why}${d.by || e.by ? ` by ${d.by || e.by}` : ""}` });
      }),
    );
    const plotDiv = $("run-view-plots");
    if (cycles.ok && cycles.data) {
      if (!plotDiv.classList.contains("js-plotly-plot")) plotDiv.textContent = "";
      const cols = cycles.data.columns || cycles.data;
      const setPoint = [withUnit(spec.frequency_hz, "Hz"), withUnit(spec.amplitude_um, "µm"), withUnit(spec.normal_force_n, "N")].join(" / ");
      const stride = cycles.data.stride > 1 ? `, every ${cycles.data.stride}th cycle` : "";
      renderRunPlots(plotDiv, cols, `stored cycles of ${id}: ${controllerText(spec.controller)} ${setPoint}${stride}`);
      plotDiv.dataset.points = String((cols.t_s || []).length);
    } else {
      if (window.Plotly) window.Plotly.purge(plotDiv);
      plotDiv.textContent = `cycles: ${cycles.message}`;
    }
  }
}

function keyValues(title, obj) {
  const entries = Object.entries(obj || {}).filter(([, v]) => v !== undefined && v !== null && v !== "" && typeof v !== "object");
  return el(
    "dl",
    { class: "kv" },
    el("div", { class: "kv-title", text: title }),
    ...entries.map(([k, v]) => el("div", { dataset: { key: k } }, el("dt", { text: words(k) }), el("dd", { text: typeof v === "number" ? withUnit(v, unitOf(k), 5) : String(v) }))),
  );
}

const ACTIONS = {
  start: "start asked",
  stop: "stop asked",
  abort: "abort asked",
  acknowledge: "trip acknowledged",
  result: "result entered",
  delete_run: "run deleted",
  queue_add: "added to the queue",
  queue_reorder: "queue reordered",
  queue_remove: "removed from the queue",
  queue_confirm: "specimens mounted (queue item confirmed)",
  queue_pause: "queue paused",
  queue_resume: "queue resumed",
};

/** An event other than a state change or centring, in words. */
function eventText(d, e) {
  if (d.type === "action" || d.action) return ACTIONS[d.action] || plainText(d.action);
  if (d.type === "trip") return "trip";
  if (d.type === "link") return d.ok ? "rig link back" : `rig link silent${d.silent_s ? ` for ${num(d.silent_s)} s` : ""}`;
  if (d.type === "storage_error") return `storage error: ${d.message || ""}`;
  if (d.type === "retention") return d.action === "drop" ? "full-rate samples removed (retention)" : `full-rate samples thinned to 1 in ${d.factor} (retention)`;
  return plainText(d.type || e.type || "event");
}

/** The centring move before the drive, in words. */
function centringText(v) {
  const how = v.centred ? "centred" : "not centred (timeout)";
  return `plate ${how}: ${num(v.start_offset_um)} µm → ${num(v.offset_um)} µm in ${num(v.duration_s)} s`;
}
