// Scar results and recipe conformance of one run (the history's per-run view).
//
// * The entry form (operator only) posts a ScarInput to POST /api/runs/{id}/result. Every
//   field is checked inline with the server's bounds (scar 0-2000 µm exclusive, RH 0-100 %,
//   air -20-50 °C, fluid -20-150 °C; air temperature as a mean OR start and end readings);
//   nothing is sent while a field is wrong. A 422 from the server is shown on the field it
//   names (or on the air temperature for the "mean or start and end" rule).
// * The stored result: MWSD, AVP, WS1.4 when the recipe asks for it, the value judged, and
//   one verdict line per spec limit with pass / fail; a result within the method's
//   reproducibility R of a limit is flagged, because the method cannot tell it from the limit.
// * The conformance report: status badge and a per-parameter table ("not measured" said so).
//
// resultCell() / conformanceCell() are the compact forms for the history table.

import { api, fieldErrors } from "./api.js";
import { el, markField, num, plainText, words } from "./format.js";

const FIELDS = [
  { name: "scar_x_um", label: "Scar x (across the stroke)", unit: "µm", xmin: 0, xmax: 2000, required: true },
  { name: "scar_y_um", label: "Scar y (along the stroke)", unit: "µm", xmin: 0, xmax: 2000, required: true },
  { name: "relative_humidity_start_pct", label: "Lab RH at start", unit: "%", min: 0, max: 100, required: true },
  { name: "relative_humidity_end_pct", label: "Lab RH at end", unit: "%", min: 0, max: 100, required: true },
  { name: "air_temperature_c", label: "Air temperature, mean", unit: "°C", min: -20, max: 50, mode: "mean" },
  { name: "air_temperature_start_c", label: "Air temperature at start", unit: "°C", min: -20, max: 50, mode: "ends" },
  { name: "air_temperature_end_c", label: "Air temperature at end", unit: "°C", min: -20, max: 50, mode: "ends" },
  { name: "fluid_temperature_c", label: "Fluid temperature", unit: "°C", min: -20, max: 150, optional: true },
];
const AIR_FIELDS = FIELDS.filter((f) => f.mode).map((f) => f.name);
// The ambient fields the rig measures (pre-filled from the run's summary).
const AMBIENT_FIELDS = ["air_temperature_start_c", "air_temperature_end_c", "relative_humidity_start_pct", "relative_humidity_end_pct"];
const round1 = (v) => Math.round(v * 10) / 10;

/**
 * Values the rig recorded for the form: ambient air T and RH at start and end (°C, %, to
 * 0.1), the mean bath temperature, and the simulated rig's predicted scar axes (µm, to 1).
 */
export function recordedInputs(summary) {
  const s = summary || {};
  const ok = (v) => typeof v === "number" && Number.isFinite(v);
  const ambient = {};
  if (ok(s.ambient_temperature_c_start) && ok(s.ambient_temperature_c_end) && ok(s.ambient_rh_pct_start) && ok(s.ambient_rh_pct_end)) {
    ambient.air_temperature_start_c = round1(s.ambient_temperature_c_start);
    ambient.air_temperature_end_c = round1(s.ambient_temperature_c_end);
    ambient.relative_humidity_start_pct = round1(s.ambient_rh_pct_start);
    ambient.relative_humidity_end_pct = round1(s.ambient_rh_pct_end);
  }
  const fluid = ok(s.fluid_temperature_c_mean) ? round1(s.fluid_temperature_c_mean) : null;
  const scar = ok(s.simulated_scar_x_um) && ok(s.simulated_scar_y_um) ? { scar_x_um: Math.round(s.simulated_scar_x_um), scar_y_um: Math.round(s.simulated_scar_y_um) } : null;
  return { ambient: Object.keys(ambient).length ? ambient : null, fluid, scar };
}

const SHORT_SPEC = { "Worldwide Fuel Charter": "WWFC", "ASTM D975": "D975" };
const PARAM_STATUS = {
  in_band: "in band",
  out_of_band: "out of band",
  not_measured: "not measured",
  no_samples: "no samples after settling",
  no_tolerance: "not banded",
};
const CONF_STATUS = { conforming: "conforming", non_conforming: "non-conforming", incomplete: "incomplete" };

const fixed = (v, digits, unit) => (typeof v === "number" && Number.isFinite(v) ? `${v.toFixed(digits)}${unit ? ` ${unit}` : ""}` : "—");
const basisLabel = (b) => (b === "ws1.4" ? "WS1.4" : "MWSD");

function boundsText(f) {
  const lo = f.min !== undefined ? `≥ ${num(f.min)}` : `> ${num(f.xmin)}`;
  const hi = f.max !== undefined ? `≤ ${num(f.max)}` : `< ${num(f.xmax)}`;
  return `${lo}, ${hi} ${f.unit}${f.optional ? " · optional" : ""}`;
}

/** {ok, value, message} for one field's text (value null: empty and allowed). */
function parseField(f, input, required) {
  const raw = input.value.trim();
  if (input.validity && input.validity.badInput) return { ok: false, message: `${f.label}: not a number` };
  if (raw === "") return required ? { ok: false, message: `${f.label}: a value is needed` } : { ok: true, value: null };
  const v = Number(raw);
  if (!Number.isFinite(v)) return { ok: false, message: `${f.label}: not a number` };
  const u = ` ${f.unit}`;
  if (f.min !== undefined && v < f.min) return { ok: false, message: `${f.label} must be ≥ ${num(f.min)}${u}` };
  if (f.xmin !== undefined && v <= f.xmin) return { ok: false, message: `${f.label} must be > ${num(f.xmin)}${u}` };
  if (f.max !== undefined && v > f.max) return { ok: false, message: `${f.label} must be ≤ ${num(f.max)}${u}` };
  if (f.xmax !== undefined && v >= f.xmax) return { ok: false, message: `${f.label} must be < ${num(f.xmax)}${u}` };
  return { ok: true, value: v };
}

/** The entry form for run `runId`; onSaved(record) after the server stored it. */
class ResultForm {
  constructor(runId, stored, { disabledReason, onSaved, summary }) {
    this.runId = runId;
    this.onSaved = onSaved;
    this.sending = false;
    this.entries = new Map();
    this.recorded = recordedInputs(summary);
    let inputs = stored && stored.inputs ? stored.inputs : {};
    if (!stored) {
      // a new result: start from what the rig recorded (the operator may override)
      inputs = { ...(this.recorded.ambient || {}) };
      if (this.recorded.fluid !== null) inputs.fluid_temperature_c = this.recorded.fluid;
      if (this.recorded.ambient) inputs.air_temperature_c = null;
    }
    const ends = inputs.air_temperature_c === null && inputs.air_temperature_start_c !== null && inputs.air_temperature_start_c !== undefined;
    this.mode = el(
      "select",
      { id: "rf-air-mode", name: "air_mode", "aria-label": "air temperature given as" },
      el("option", { value: "mean", text: "one mean reading" }),
      el("option", { value: "ends", text: "start and end readings" }),
    );
    this.mode.value = ends ? "ends" : "mean";
    const grid = el("div", { class: "field-grid" });
    for (const f of FIELDS) {
      if (f.name === AIR_FIELDS[0]) {
        grid.append(
          el("div", { class: "field rf-mode" }, el("label", { for: "rf-air-mode", text: "Air temperature given as" }), this.mode, el("small", { class: "hint", text: "a mean, or start and end readings" })),
        );
      }
      const id = `rf-${f.name}`;
      const input = el("input", { id, name: f.name, type: "number", step: "any", inputmode: "decimal", min: f.min ?? f.xmin, max: f.max ?? f.xmax, placeholder: f.optional ? "not recorded" : "" });
      if (inputs[f.name] !== null && inputs[f.name] !== undefined) input.value = String(inputs[f.name]);
      const error = el("span", { class: "field-error", id: `${id}-error`, role: "alert" });
      input.setAttribute("aria-describedby", error.id);
      const row = el(
        "div",
        { class: `field rf-field${f.mode ? ` rf-air rf-air-${f.mode}` : ""}`, dataset: { name: f.name } },
        el("label", { for: id }, f.label, el("span", { class: "unit", text: ` (${f.unit})` })),
        input,
        el("small", { class: "hint", text: boundsText(f) }),
        error,
      );
      const entry = { f, input, error, row };
      this.entries.set(f.name, entry);
      const live = () => {
        this.check(entry);
        this.formError.textContent = "";
        this.showSources();
      };
      input.addEventListener("input", live);
      input.addEventListener("change", live);
      grid.append(row);
    }
    this.mode.addEventListener("change", () => {
      this.applyMode();
      this.showSources();
    });
    this.prefillNote = el("p", { id: "rf-prefill", class: "rf-prefill", role: "status" });
    this.simNote = null;
    if (this.recorded.scar) {
      const { scar_x_um: x, scar_y_um: y } = this.recorded.scar;
      const use = el("button", { type: "button", id: "rf-use-simulated", class: "small", text: "use the simulated scar" });
      use.addEventListener("click", () => {
        this.entries.get("scar_x_um").input.value = String(x);
        this.entries.get("scar_y_um").input.value = String(y);
        for (const name of ["scar_x_um", "scar_y_um"]) this.check(this.entries.get(name));
        this.showSources();
      });
      this.simNote = el("p", { id: "rf-simulated", class: "rf-sim" }, `Simulated rig's predicted scar: x ${x} µm, y ${y} µm (MWSD ${num((x + y) / 2)} µm), not a measurement. `, use);
    }
    this.button = el("button", { type: "submit", id: "result-submit", class: "primary", text: stored ? "Save corrected result" : "Save result" });
    this.formError = el("p", { id: "result-form-error", class: "error", role: "alert" });
    this.status = el("p", { id: "result-form-status", class: "action-message", role: "status" });
    this.fieldset = el("fieldset", { class: "rf-fieldset" }, this.prefillNote, this.simNote, grid, el("div", { class: "rf-buttons" }, this.button), this.formError, this.status);
    this.form = el("form", { id: "result-form", class: "result-form", novalidate: true }, this.fieldset);
    if (disabledReason) {
      this.fieldset.disabled = true;
      this.status.textContent = disabledReason;
    }
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
    this.applyMode();
    this.showSources();
  }

  /** "measured" while the ambient fields hold what the rig recorded, else "operator". */
  ambientSource() {
    const rec = this.recorded.ambient;
    if (!rec || this.mode.value !== "ends") return "operator";
    for (const name of AMBIENT_FIELDS) {
      const v = Number(this.entries.get(name).input.value.trim());
      if (this.entries.get(name).input.value.trim() === "" || Math.abs(v - rec[name]) > 1e-9) return "operator";
    }
    return "measured";
  }

  /** "simulated" while the scar fields hold the simulated prediction, else "measured". */
  scarSource() {
    const sim = this.recorded.scar;
    if (!sim) return "measured";
    const same = ["scar_x_um", "scar_y_um"].every((n) => Number(this.entries.get(n).input.value) === sim[n]);
    return same ? "simulated" : "measured";
  }

  showSources() {
    const node = this.prefillNote;
    const source = this.ambientSource();
    node.dataset.source = source;
    if (!this.recorded.ambient) node.textContent = "No ambient record from the rig: enter the lab air temperature and RH.";
    else if (source === "measured") node.textContent = "Air temperature and RH pre-filled from the rig's ambient record (start → end). Edit them to override; the override is recorded with the result.";
    else node.textContent = "Ambient values differ from the rig's record: saved as the operator's override (ambient_source = operator).";
  }

  applyMode() {
    const mode = this.mode.value;
    for (const name of AIR_FIELDS) {
      const entry = this.entries.get(name);
      entry.row.hidden = entry.f.mode !== mode;
      if (entry.row.hidden) markField(entry, "");
    }
  }

  required(f) {
    if (f.mode) return f.mode === this.mode.value;
    return !f.optional;
  }

  check(entry) {
    const res = parseField(entry.f, entry.input, this.required(entry.f));
    markField(entry, res.ok ? "" : res.message);
    return res;
  }

  /** The ScarInput, or null (fields marked) when a field is wrong. */
  collect() {
    const out = {};
    const bad = [];
    for (const entry of this.entries.values()) {
      if (entry.row.hidden) continue;
      const res = this.check(entry);
      if (!res.ok) bad.push(entry);
      else if (res.value !== null) out[entry.f.name] = res.value;
    }
    if (bad.length) {
      bad[0].input.focus();
      this.formError.textContent = `${bad.length} field${bad.length > 1 ? "s" : ""} to fix; nothing was sent.`;
      return null;
    }
    this.formError.textContent = "";
    out.ambient_source = this.ambientSource();
    out.scar_source = this.scarSource();
    return out;
  }

  async submit() {
    if (this.sending || this.fieldset.disabled) return;
    const scar = this.collect();
    if (!scar) return;
    this.sending = true;
    this.button.disabled = true;
    this.status.textContent = "saving…";
    this.status.dataset.kind = "info";
    try {
      const res = await api.saveResult(this.runId, scar);
      if (res.ok) {
        this.status.textContent = "result saved";
        this.status.dataset.kind = "ok";
        this.onSaved(res.data);
      } else {
        this.status.textContent = "";
        this.showServerErrors(res);
      }
    } finally {
      this.sending = false;
      this.button.disabled = false;
    }
  }

  /** A 422 on the fields it names; anything else (409, 403, ...) under the form. */
  showServerErrors(res) {
    const errors = res.status === 422 ? fieldErrors(res.data && res.data.detail) : [];
    const loose = [];
    for (const { path, msg } of errors) {
      let entry = this.entries.get(path);
      if (!entry && /air.temperature/i.test(msg)) entry = [...this.entries.values()].find((e) => e.f.mode && !e.row.hidden);
      if (entry) {
        markField(entry, msg);
        entry.input.focus();
      } else {
        loose.push(path ? `${path}: ${msg}` : msg);
      }
    }
    this.formError.textContent = errors.length
      ? `refused by the server${loose.length ? `: ${loose.join("; ")}` : " (see the fields)"}`
      : `not saved: ${res.message}`;
  }
}

function figure(key, value, extra = {}) {
  return el("div", { class: `fig${extra.cls ? ` ${extra.cls}` : ""}`, title: extra.title }, el("span", { class: "fig-k", text: key }), el("span", { class: "fig-v mono", id: extra.id, text: value }));
}

/** The stored result: figures, verdict lines, warnings, inputs. */
export function resultDisplay(r) {
  const inputs = r.inputs || {};
  const air =
    inputs.air_temperature_c !== null && inputs.air_temperature_c !== undefined
      ? fixed(inputs.air_temperature_c, 1, "°C")
      : `${fixed(inputs.air_temperature_start_c, 1, "")} → ${fixed(inputs.air_temperature_end_c, 1, "°C")}`;
  const verdicts = (r.verdicts || []).map((v) => {
    const near = v.within_reproducibility === true;
    return el(
      "li",
      {
        class: `verdict ${v.passes ? "pass" : "fail"}${near ? " near-limit" : ""}`,
        dataset: { spec: v.spec, passes: String(v.passes), within: String(v.within_reproducibility) },
      },
      el("span", { class: "verdict-badge", text: v.passes ? "PASS" : "FAIL" }),
      el("span", { class: "verdict-spec", text: `${v.spec} ≤ ${num(v.limit_um)} µm` }),
      el("span", { class: "verdict-text", text: v.text }),
      near
        ? el("span", {
            class: "near-warning",
            text: `⚠ within the reproducibility (R = ${num(v.reproducibility_um)} µm) of the limit: the method cannot tell this result from ${num(v.limit_um)} µm`,
          })
        : null,
    );
  });
  return el(
    "div",
    { id: "result-display", class: "result-display", dataset: { basis: r.result_basis } },
    el(
      "div",
      { class: "result-figures" },
      figure("MWSD", fixed(r.mwsd_um, 1, "µm"), { id: "result-mwsd", title: "(x + y) / 2" }),
      figure("AVP", fixed(r.avp_kpa, 3, "kPa"), { id: "result-avp", title: r.vapour_pressure_formula }),
      r.ws14_um !== null && r.ws14_um !== undefined
        ? figure("WS1.4", fixed(r.ws14_um, 1, "µm"), { id: "result-ws14", title: `MWSD + HCF × (1.4 − AVP), HCF ${num(r.hcf_um_per_kpa)} µm/kPa` })
        : null,
      figure("judged", `${basisLabel(r.result_basis)} ${fixed(r.result_um, 1, "µm")}`, { id: "result-judged", cls: "fig-judged" }),
      figure("reproducibility R", r.reproducibility_um !== null && r.reproducibility_um !== undefined ? `${num(r.reproducibility_um)} µm` : "not known", { id: "result-r" }),
    ),
    r.standard_result === false
      ? el(
          "p",
          { id: "result-not-standard", class: "not-standard" },
          el("b", { text: "Not a standard result: " }),
          plainText(r.reason) || "the run did not follow a standard method as written",
          ". No pass/fail is given.",
        )
      : el("ul", { id: "result-verdicts", class: "verdicts" }, ...verdicts),
    (r.history || []).length
      ? el(
          "ul",
          { id: "result-history", class: "muted small" },
          ...r.history.map((h) =>
            el("li", { text: `replaced: MWSD ${fixed(h.mwsd_um, 1, "µm")} (entered by ${h.entered_by || "?"}), changed by ${h.replaced_by} at ${new Date(h.replaced_at * 1000).toLocaleString()}` }),
          ),
        )
      : null,
    (r.warnings || []).length ? el("ul", { class: "result-warnings" }, ...r.warnings.map((w) => el("li", { text: `⚠ ${plainText(w)}` }))) : null,
    el("p", {
      class: "muted small",
      text:
        `measured: x ${fixed(inputs.scar_x_um, 0, "µm")}, y ${fixed(inputs.scar_y_um, 0, "µm")}; air ${air}; ` +
        `RH ${fixed(inputs.relative_humidity_start_pct, 1, "")} → ${fixed(inputs.relative_humidity_end_pct, 1, "%")} (mean ${fixed(r.relative_humidity_mean_pct, 1, "%")})` +
        `${inputs.fluid_temperature_c !== null && inputs.fluid_temperature_c !== undefined ? `; fluid ${fixed(inputs.fluid_temperature_c, 1, "°C")}` : ""}` +
        `; recipe ${r.recipe_name} (edition ${r.recipe_edition}); ${r.humidity_correction === "ws1.4" ? "humidity-corrected to 1.4 kPa" : "no humidity correction"}`,
    }),
    el("p", {
      id: "result-sources",
      class: "muted small",
      dataset: { ambient: inputs.ambient_source || "", scar: inputs.scar_source || "" },
      text: `ambient: ${inputs.ambient_source === "measured" ? "as the rig recorded it" : inputs.ambient_source === "operator" ? "entered or overridden by the operator" : "not stated"}; scar: ${inputs.scar_source === "simulated" ? "the simulated rig's prediction (not a measurement)" : inputs.scar_source === "measured" ? "measured" : "not stated"}`,
    }),
  );
}

function band(p) {
  const u = p.unit ? ` ${p.unit}` : "";
  if (p.lower !== null && p.lower !== undefined && p.upper !== null && p.upper !== undefined) return `${num(p.lower)} – ${num(p.upper)}${u}`;
  if (p.lower !== null && p.lower !== undefined) return `≥ ${num(p.lower)}${u}`;
  if (p.upper !== null && p.upper !== undefined) return `≤ ${num(p.upper)}${u}`;
  return p.nominal !== null && p.nominal !== undefined ? `${num(p.nominal)}${u} (no band)` : "—";
}

function observed(p) {
  if (p.observed_min === null || p.observed_min === undefined) return "—";
  const u = p.unit ? ` ${p.unit}` : "";
  return p.observed_min === p.observed_max ? `${num(p.observed_min, 5)}${u}` : `${num(p.observed_min, 5)} – ${num(p.observed_max, 5)}${u}`;
}

/** The conformance report, or why there is none. */
export function conformanceDisplay(conf, run) {
  if (!conf) {
    const recipe = (run.spec && run.spec.recipe) || run.recipe;
    const why = !recipe
      ? "No recipe: this run is not judged against a recipe condition."
      : run.live
        ? "Judged against the recipe when the run ends."
        : "No conformance report stored for this run.";
    return el("p", { id: "conformance-none", class: "muted", text: why });
  }
  const rows = (conf.parameters || []).map((p) =>
    el(
      "tr",
      { dataset: { parameter: p.parameter, status: p.status } },
      el("td", { text: words(p.parameter) }),
      el("td", { text: band(p) }),
      el("td", { text: observed(p) }),
      el("td", { text: p.share_in_band !== null && p.share_in_band !== undefined ? `${(100 * p.share_in_band).toFixed(1)} %` : "—" }),
      el("td", {}, el("span", { class: `pstatus pstatus-${p.status}`, text: PARAM_STATUS[p.status] || p.status })),
      el("td", { class: "small muted", text: plainText(p.note) }),
    ),
  );
  return el(
    "div",
    { id: "conformance-display", dataset: { status: conf.status } },
    el(
      "p",
      {},
      el("span", { id: "conformance-status", class: `conf conf-${conf.status}`, text: CONF_STATUS[conf.status] || conf.status }),
      el("span", {
        class: "muted small",
        text: ` settle ${num(conf.settle_s)} s · planned ${num(conf.duration_planned_s)} s · ran ${num(conf.duration_observed_s)} s${conf.completed ? "" : " (not the full duration)"}`,
      }),
    ),
    el(
      "table",
      { id: "conformance-table", class: "conf-table" },
      el("thead", {}, el("tr", {}, ...["parameter", "band", "observed", "in band", "status", "note"].map((h) => el("th", { text: h })))),
      el("tbody", {}, ...rows),
    ),
    (conf.notes || []).length ? el("ul", { class: "conf-notes small muted" }, ...conf.notes.map((n) => el("li", { text: plainText(n) }))) : null,
  );
}

/**
 * Fill `box` with the run's result (display and, for the operator, the entry form) and its
 * conformance report. `run` is GET /api/runs/{id}; onSaved(record) after a result is stored.
 */
export function renderRunResults(box, run, { operator, onSaved }) {
  const runId = run.run_id || run.id;
  const resultBox = el("section", { id: "run-result", class: "run-result" }, el("h3", { text: "Result" }));
  const confBox = el("section", { id: "run-conformance", class: "run-conformance" }, el("h3", { text: "Recipe conformance" }));
  const draw = (record) => {
    resultBox.replaceChildren(el("h3", { text: "Result" }));
    if (record) resultBox.append(resultDisplay(record));
    else resultBox.append(el("p", { id: "result-none", class: "muted", text: "No scar measurement entered yet." }));
    if (!operator) {
      resultBox.append(el("p", { class: "muted small", text: "Results are entered by the operator." }));
      return;
    }
    const live = Boolean(run.live) || ["heating", "stabilising", "starting", "running"].includes(run.outcome);
    const form = new ResultForm(runId, record, {
      summary: run.summary,
      disabledReason: live ? "The run is still going: enter the scar measurement after it ends." : "",
      onSaved: (saved) => {
        draw(saved);
        onSaved(saved);
      },
    });
    if (record) {
      resultBox.append(el("details", { class: "rf-details" }, el("summary", { text: "correct the measurement" }), form.form));
    } else {
      resultBox.append(el("h4", { text: "Enter the scar measurement" }), form.form);
    }
  };
  draw(run.result || null);
  confBox.append(conformanceDisplay(run.conformance || null, run));
  box.replaceChildren(resultBox, confBox);
}

/** History table: "WS1.4 418 µm" and a chip per spec limit ("EN 590 passes", "(near the
 * limit)" within the reproducibility R of it). */
export function resultCell(r) {
  if (!r) return el("span", { class: "muted", text: "—" });
  const chips = (r.verdicts || []).map((v) =>
    el("span", {
      class: `chip ${v.passes ? "chip-pass" : "chip-fail"}${v.within_reproducibility ? " chip-near" : ""}`,
      title: v.text,
      text: `${SHORT_SPEC[v.spec] || v.spec} ${v.passes ? "passes" : "fails"}${v.within_reproducibility ? " (near the limit)" : ""}`,
    }),
  );
  const verdictWords = r.standard_result === false
    ? [el("span", { class: "chip chip-nonstd", title: r.reason || "", text: "not a standard result" })]
    : chips.length
      ? chips.flatMap((c) => [c, " "])
      : [];
  return el("span", { class: "result-cell" }, el("b", { class: "mono", text: `${basisLabel(r.result_basis)} ${fixed(r.result_um, 0, "µm")}` }), " ", ...verdictWords);
}

export function conformanceCell(conf) {
  if (!conf) return el("span", { class: "muted", text: "—" });
  return el("span", { class: `conf conf-${conf.status}`, text: CONF_STATUS[conf.status] || conf.status });
}
