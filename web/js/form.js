// The test form, generated from the TestSpec JSON schema (GET /api/spec/schema).
//
// Numbers get their unit from the field name, their bounds from minimum / maximum /
// exclusiveMinimum / exclusiveMaximum, and an inline message as soon as a value is out of
// bounds. collect() returns the spec only when every field is valid; otherwise it marks the
// fields and returns null, so nothing is sent. The server checks everything again (422 errors
// name the field and are shown on it by showServerErrors()). Booleans are checkboxes; a
// nullable object (the operator's start checklist) is a group with a "give" checkbox: while
// it is unchecked the group is sent as null and its fields are not checked.
//
// The amplitude's bound follows the travel limit (the server refuses a travel limit that is
// not more than 1.05 × the amplitude): its hint says the largest amplitude the current limit
// allows, and a refusal is shown on the field the operator typed last of the two, in words.
// The operator's name comes from the login (setOperator), read-only while access control is
// on.

/** The travel limit must exceed this multiple of the amplitude (server/spec.py). */
export const TRAVEL_MARGIN = 1.05;
const AMPLITUDE = "amplitude_um";
const TRAVEL = "limits.travel_limit_um";

/** The largest amplitude (µm, one decimal) that a travel limit (µm) allows. */
export function maxAmplitudeFor(travel) {
  let a = Math.floor((travel / TRAVEL_MARGIN) * 10) / 10;
  if (a * TRAVEL_MARGIN >= travel) a = Math.round((a - 0.1) * 10) / 10;
  return a;
}

import { el, labelOf, markField, num, unitOf } from "./format.js";

/** Rules across fields that the schema cannot express (the server's model validator). */
const CROSS_RULES = [
  (v) =>
    v.controller === "off" ? { path: "controller", message: "controller 'off' cannot run a test" } : null,
  (v) =>
    v.controller === "open-loop" && (v.voltage_amplitude_v === null || v.voltage_amplitude_v === undefined)
      ? { path: "voltage_amplitude_v", message: "the open-loop controller needs a drive amplitude" }
      : null,
];

const GAIN_NAME = /^[A-Za-z_][A-Za-z0-9_]*$/;

function resolve(root, node) {
  if (node && node.$ref) {
    const name = node.$ref.split("/").pop();
    const target = (root.$defs || root.definitions || {})[name] || {};
    const rest = { ...node };
    delete rest.$ref;
    return { ...target, ...rest };
  }
  return node || {};
}

/** Describe one schema property as a field: kind, bounds, unit, default. */
function describe(root, name, prop, path) {
  let p = resolve(root, prop);
  let nullable = false;
  if (Array.isArray(p.anyOf)) {
    const options = p.anyOf.map((o) => resolve(root, o));
    const nonNull = options.filter((o) => o.type !== "null");
    nullable = nonNull.length < options.length;
    if (nonNull.length === 1) p = { ...nonNull[0], ...p, anyOf: undefined };
  }
  // a $ref'd enum's own description (of the type, not of this field) is no help as a hint
  const description = (prop && prop.$ref && p.type !== "object" ? prop.description : p.description) || "";
  const field = {
    name,
    path,
    label: labelOf(name),
    unit: unitOf(name, description),
    description,
    default: p.default,
    nullable,
  };
  if (p.type === "object" && p.properties) {
    return { ...field, kind: "object", title: p.title || field.label, description: p.description || "", props: p.properties };
  }
  if (p.type === "object" && p.additionalProperties && p.additionalProperties.type === "number") {
    return { ...field, kind: "numbermap", default: p.default || {} };
  }
  if (Array.isArray(p.enum)) return { ...field, kind: "enum", options: p.enum };
  if (p.type === "boolean") return { ...field, kind: "boolean" };
  if (p.type === "number" || p.type === "integer") {
    return {
      ...field,
      kind: p.type,
      min: p.minimum,
      max: p.maximum,
      xmin: p.exclusiveMinimum,
      xmax: p.exclusiveMaximum,
    };
  }
  if (p.type === "string") {
    return { ...field, kind: (p.maxLength || 0) > 1000 ? "text" : "string", maxLength: p.maxLength };
  }
  return { ...field, kind: "unsupported" };
}

function boundsText(f) {
  const u = f.unit ? ` ${f.unit}` : "";
  const lo = f.min !== undefined ? `≥ ${num(f.min)}` : f.xmin !== undefined ? `> ${num(f.xmin)}` : "";
  const hi = f.max !== undefined ? `≤ ${num(f.max)}` : f.xmax !== undefined ? `< ${num(f.xmax)}` : "";
  return [lo, hi].filter(Boolean).join(", ") + (lo || hi ? u : "");
}

/** Fields the operator fills first (always shown), and fields the form never shows. */
const SAMPLE = new Set(["operator", "sample_label", "specimen_ball", "specimen_disc", "notes"]);
const HIDDEN = new Set(["standard_method", "non_standard_reason"]);
const LABEL_PATHS = new Set(["operator", "specimen_label", "recipe", "recipe_condition"]);

/** The server's travel-limit refusal ("limits.travel_limit_um (1000.0) must exceed 1.05 x
 * amplitude_um (1000.0)") as words for the amplitude field, or null for another message. */
function travelRefusal(msg) {
  const m = /^limits\.travel_limit_um \(([\d.eE+-]+)\) must exceed 1\.05 x amplitude_um \(([\d.eE+-]+)\)/.exec(msg);
  return m ? amplitudeMessage(Number(m[2]), Number(m[1])) : null;
}

function amplitudeMessage(amplitude, travel) {
  return `Amplitude ${num(amplitude)} µm is too large for the ${num(travel)} µm travel limit: at most ${num(maxAmplitudeFor(travel))} µm (the limit must be more than 1.05 × the amplitude). Lower the amplitude, or raise the travel limit under Advanced.`;
}

function travelMessage(amplitude, travel) {
  return `Travel limit ${num(travel)} µm is too small for the ${num(amplitude)} µm amplitude: it must be more than ${num(TRAVEL_MARGIN * amplitude)} µm (1.05 × the amplitude).`;
}

export class SpecForm {
  constructor(container, onChange) {
    this.container = container;
    this.onChange = onChange || (() => {});
    this.fields = new Map(); // path -> {f, input, error, group}
    this.optional = new Map(); // path of a nullable group -> its "give" checkbox
    this.formError = document.getElementById("form-error");
    this.lastTyped = AMPLITUDE; // of the amplitude and the travel limit, the one typed last
    this.operatorName = null; // from the login (null: typed, no access control)
  }

  /** The operator's name from the login: the field shows it, read-only (null: editable). */
  setOperator(name) {
    this.operatorName = name || null;
    this.applyOperator();
  }

  applyOperator() {
    const entry = this.fields.get("operator");
    if (!entry) return;
    entry.input.readOnly = this.operatorName !== null;
    if (this.operatorName !== null) entry.input.value = this.operatorName;
    if (entry.hint) entry.hint.textContent = this.operatorName !== null ? "from your login" : "your name";
  }

  build(schema) {
    this.fields.clear();
    this.optional.clear();
    this.container.replaceChildren();
    const props = schema.properties || {};
    const main = el("div", { class: "field-grid" });
    const labels = el("div", { class: "field-grid" });
    const sample = el("div", { class: "field-grid" });
    const groups = [];
    let checklist = null;
    for (const [name, prop] of Object.entries(props)) {
      if (HIDDEN.has(name)) continue;
      const f = describe(schema, name, prop, name);
      if (name === "checklist") checklist = this.group(schema, f, 0);
      else if (f.kind === "object") groups.push(this.group(schema, f, 0));
      else if (SAMPLE.has(name)) sample.append(this.row(f));
      else if (f.kind === "string" || f.kind === "text") labels.append(this.row(f));
      else if (f.kind !== "unsupported") main.append(this.row(f));
    }
    if (checklist) {
      checklist.open = true;
      checklist.classList.add("checklist");
    }
    this.advanced = el(
      "details",
      { class: "group advanced", id: "advanced" },
      el("summary", { id: "advanced-summary", text: "Advanced (engineering settings)" }),
      el("div", { class: "group" }, main),
      el("details", { class: "group" }, el("summary", { text: "Labels" }), labels),
      ...groups,
    );
    this.container.append(
      el("div", { class: "group sample-group" }, el("h3", { text: "Sample and specimens" }), sample),
      checklist,
      this.advanced,
    );
    this.baseline = null;
    this.applyOperator();
    this.updateAmplitudeHint();
  }

  /** The amplitude's hint with the bound the current travel limit sets. */
  updateAmplitudeHint() {
    const amp = this.fields.get(AMPLITUDE);
    const travel = this.travelValue();
    if (!amp || !amp.hint || travel === null) return;
    const max = Math.min(amp.f.max ?? Infinity, maxAmplitudeFor(travel));
    amp.hint.textContent = `> 0, ≤ ${num(max)} µm with the ${num(travel)} µm travel limit · ${amp.f.description}`;
    amp.hint.dataset.max = String(max);
  }

  /** The travel limit typed (µm), or null when it is not a number. */
  travelValue() {
    const entry = this.fields.get(TRAVEL);
    const v = entry ? Number(entry.input.value) : NaN;
    return entry && entry.input.value.trim() !== "" && Number.isFinite(v) && v > 0 ? v : null;
  }

  amplitudeValue() {
    const entry = this.fields.get(AMPLITUDE);
    const v = entry ? Number(entry.input.value) : NaN;
    return entry && entry.input.value.trim() !== "" && Number.isFinite(v) ? v : null;
  }

  /** The travel rule on the field typed last: a message, or "" when the pair is fine. */
  travelRule(path) {
    const a = this.amplitudeValue();
    const travel = this.travelValue();
    if (a === null || travel === null || travel > TRAVEL_MARGIN * a) return "";
    const onTravel = this.lastTyped === TRAVEL;
    if (path === AMPLITUDE && !onTravel) return amplitudeMessage(a, travel);
    if (path === TRAVEL && onTravel) return travelMessage(a, travel);
    return "";
  }

  /** Remember the method's values: an engineering field changed from them marks the test. */
  markBaseline(active) {
    this.baseline = active ? new Map() : null;
    for (const entry of this.fields.values()) {
      if (this.baseline && this.isEngineering(entry)) this.baseline.set(entry.f.path, this.rawValue(entry));
    }
    this.updateChanged();
  }

  isEngineering(entry) {
    return this.advanced && this.advanced.contains(entry.row) && !LABEL_PATHS.has(entry.f.path);
  }

  rawValue(entry) {
    return entry.input.type === "checkbox" ? String(entry.input.checked) : entry.input.value;
  }

  /** The engineering fields changed from the method's values: [{label, from, to}]. */
  changed() {
    if (!this.baseline) return [];
    const out = [];
    for (const [path, was] of this.baseline) {
      const entry = this.fields.get(path);
      const now = entry ? this.rawValue(entry) : was;
      if (now !== was) out.push({ path, label: entry.f.label, from: was, to: now });
    }
    return out;
  }

  updateChanged() {
    const changed = new Set(this.changed().map((c) => c.path));
    for (const entry of this.fields.values()) {
      if (changed.has(entry.f.path)) entry.row.dataset.changed = "true";
      else delete entry.row.dataset.changed;
    }
    const summary = document.getElementById("advanced-summary");
    if (summary) summary.dataset.changed = String(changed.size > 0);
  }

  group(schema, f, depth, optional = null) {
    const grid = el("div", { class: "field-grid" });
    const nested = [];
    let give = null;
    if (f.nullable) {
      give = el("input", { type: "checkbox", id: `f-${f.path.replace(/\./g, "-")}-give`, class: "give" });
      this.optional.set(f.path, give);
      give.addEventListener("change", () => {
        for (const entry of this.fields.values()) if (entry.group === f.path) markField(entry, "");
        grid.classList.toggle("off", !give.checked);
        this.onChange(f.path);
      });
      grid.classList.add("off");
    }
    const owner = f.nullable ? f.path : optional;
    for (const [name, prop] of Object.entries(f.props)) {
      const sub = describe(schema, name, prop, `${f.path}.${name}`);
      if (sub.kind === "object") nested.push(this.group(schema, sub, depth + 1, owner));
      else if (sub.kind !== "unsupported") {
        grid.append(this.row(sub));
        this.fields.get(sub.path).group = owner;
      }
    }
    const title = `${labelOf(f.name)}${f.description ? ` — ${f.description.split("\n")[0]}` : ""}`;
    const toggle = give ? el("label", { class: "give-label", for: give.id }, give, " give these (otherwise none is sent)") : null;
    return el("details", { class: `group depth-${depth}` }, el("summary", { text: title }), toggle, grid, ...nested);
  }

  /** False for a field of a nullable group the operator does not give. */
  given(entry) {
    if (!entry.group) return true;
    const give = this.optional.get(entry.group);
    return !give || give.checked;
  }

  row(f) {
    const id = `f-${f.path.replace(/\./g, "-")}`;
    let input;
    if (f.kind === "enum") {
      input = el("select", { id, name: f.path });
      for (const o of f.options) input.append(el("option", { value: o, text: o }));
      if (f.default !== undefined) input.value = f.default;
    } else if (f.kind === "number" || f.kind === "integer") {
      input = el("input", {
        id,
        name: f.path,
        type: "number",
        step: f.kind === "integer" ? "1" : "any",
        min: f.min,
        max: f.max,
        inputmode: "decimal",
        placeholder: f.nullable ? "none" : "",
      });
      if (f.default !== undefined && f.default !== null) input.value = String(f.default);
    } else if (f.kind === "boolean") {
      input = el("input", { id, name: f.path, type: "checkbox" });
      input.checked = f.default === true;
    } else if (f.kind === "numbermap") {
      input = el("input", { id, name: f.path, type: "text", placeholder: "e.g. kp=2e5, ki=1e6 (controller default when empty)" });
      input.value = Object.entries(f.default || {}).map(([k, v]) => `${k}=${v}`).join(", ");
    } else if (f.kind === "text") {
      input = el("textarea", { id, name: f.path, rows: "2", maxlength: f.maxLength });
      input.value = f.default || "";
    } else {
      input = el("input", { id, name: f.path, type: "text", maxlength: f.maxLength });
      input.value = f.default || "";
    }
    input.dataset.path = f.path;
    const error = el("span", { class: "field-error", id: `${id}-error`, role: "alert" });
    input.setAttribute("aria-describedby", error.id);
    const hint = [boundsText(f), f.description].filter(Boolean).join(" · ");
    const hintNode = hint || f.path === "operator" ? el("small", { class: "hint", id: `${id}-hint`, text: hint }) : null;
    const row = el(
      "div",
      { class: `field kind-${f.kind}`, dataset: { path: f.path } },
      el("label", { for: id, title: f.description || undefined }, f.label, f.unit ? el("span", { class: "unit", text: ` (${f.unit})` }) : null),
      input,
      hintNode,
      error,
    );
    const entry = { f, input, error, row, hint: hintNode };
    this.fields.set(f.path, entry);
    const live = () => {
      const give = entry.group ? this.optional.get(entry.group) : null;
      if (give && !give.checked) {
        give.checked = true; // editing a field of an optional group gives the group
        give.dispatchEvent(new Event("change"));
      }
      if (f.path === AMPLITUDE || f.path === TRAVEL) {
        this.lastTyped = f.path;
        this.updateAmplitudeHint();
        const other = this.fields.get(f.path === AMPLITUDE ? TRAVEL : AMPLITUDE);
        if (other) this.check(other); // its travel message, if any, moves to this field
      }
      this.check(entry);
      this.formError.textContent = "";
      if (this.baseline) this.updateChanged();
      this.onChange(f.path);
    };
    input.addEventListener("input", live);
    input.addEventListener("change", live);
    return row;
  }

  /** Parse and check one field: {ok, value, message}; shows or clears its message. */
  check(entry) {
    if (!this.given(entry)) {
      markField(entry, "");
      return { ok: true, value: null };
    }
    let res = this.parse(entry);
    if (res.ok && (entry.f.path === AMPLITUDE || entry.f.path === TRAVEL)) {
      const message = this.travelRule(entry.f.path);
      if (message) res = { ok: false, message };
    }
    markField(entry, res.ok ? "" : res.message);
    return res;
  }

  parse({ f, input }) {
    if (f.kind === "boolean") return { ok: true, value: input.checked };
    const raw = input.value.trim();
    if (f.kind === "number" || f.kind === "integer") {
      if (input.validity && input.validity.badInput) return { ok: false, message: `${f.label}: not a number` };
      if (raw === "") {
        return f.nullable ? { ok: true, value: null } : { ok: false, message: `${f.label}: a value is needed` };
      }
      const v = Number(raw);
      const u = f.unit ? ` ${f.unit}` : "";
      if (!Number.isFinite(v)) return { ok: false, message: `${f.label}: not a number` };
      if (f.kind === "integer" && !Number.isInteger(v)) return { ok: false, message: `${f.label} must be a whole number` };
      if (f.min !== undefined && v < f.min) return { ok: false, message: `${f.label} must be ≥ ${num(f.min)}${u}` };
      if (f.xmin !== undefined && v <= f.xmin) return { ok: false, message: `${f.label} must be > ${num(f.xmin)}${u}` };
      if (f.max !== undefined && v > f.max) return { ok: false, message: `${f.label} must be ≤ ${num(f.max)}${u}` };
      if (f.xmax !== undefined && v >= f.xmax) return { ok: false, message: `${f.label} must be < ${num(f.xmax)}${u}` };
      return { ok: true, value: v };
    }
    if (f.kind === "numbermap") {
      const out = {};
      for (const part of raw.split(/[,;\s]+/).filter(Boolean)) {
        const m = /^([^=:]+)[=:](.+)$/.exec(part);
        if (!m || !GAIN_NAME.test(m[1].trim())) return { ok: false, message: `${f.label}: write name=value, e.g. kp=2e5` };
        const v = Number(m[2].trim());
        if (!Number.isFinite(v)) return { ok: false, message: `${f.label}: ${m[1].trim()} is not a number` };
        out[m[1].trim()] = v;
      }
      return { ok: true, value: out };
    }
    if (f.kind === "enum") {
      return f.options.includes(input.value) ? { ok: true, value: input.value } : { ok: false, message: `${f.label}: choose one` };
    }
    if (f.maxLength !== undefined && input.value.length > f.maxLength) {
      return { ok: false, message: `${f.label}: at most ${f.maxLength} characters` };
    }
    if (f.nullable && raw === "") return { ok: true, value: null };
    return { ok: true, value: input.value };
  }

  /** The spec as an object, or null (messages shown, first bad field focused) if invalid. */
  collect() {
    const spec = {};
    const bad = [];
    for (const entry of this.fields.values()) {
      if (!this.given(entry)) {
        markField(entry, "");
        continue;
      }
      const res = this.check(entry);
      if (!res.ok) {
        bad.push(entry);
        continue;
      }
      setPath(spec, entry.f.path, res.value);
    }
    for (const [path, give] of this.optional) if (!give.checked) setPath(spec, path, null);
    if (!bad.length) {
      for (const rule of CROSS_RULES) {
        const hit = rule(spec);
        if (hit && this.fields.has(hit.path)) {
          const entry = this.fields.get(hit.path);
          markField(entry, hit.message);
          bad.push(entry);
        }
      }
    }
    if (bad.length) {
      this.reveal(bad[0]);
      this.formError.textContent = `${bad.length} field${bad.length > 1 ? "s" : ""} to fix; nothing was sent.`;
      return null;
    }
    this.formError.textContent = "";
    const changed = this.changed();
    if (changed.length) {
      spec.standard_method = false;
      spec.non_standard_reason = changed.map((c) => `${c.label} ${c.from || "none"} → ${c.to || "none"}`).join("; ").slice(0, 1000);
    }
    return spec;
  }

  /** Only these fields (those the form has), checked like collect(): {path: value} or null. */
  collectPaths(paths) {
    const out = {};
    const bad = [];
    for (const path of paths) {
      const entry = this.fields.get(path);
      if (!entry) continue;
      const res = this.check(entry);
      if (res.ok) out[path] = res.value;
      else bad.push(entry);
    }
    if (bad.length) {
      this.reveal(bad[0]);
      this.formError.textContent = `${bad.length} field${bad.length > 1 ? "s" : ""} to fix; nothing was sent.`;
      return null;
    }
    this.formError.textContent = "";
    return out;
  }

  reveal(entry) {
    for (let node = entry.row.parentElement; node; node = node.parentElement) {
      if (node.tagName === "DETAILS") node.open = true;
    }
    entry.input.focus();
  }

  /** Show a 422 from the server on the fields it names. */
  showServerErrors(detail, fallback) {
    const items = Array.isArray(detail) ? detail : [];
    const loose = [];
    for (const d of items) {
      const loc = (d.loc || []).filter((p) => p !== "body").join(".");
      let msg = String(d.msg || "").replace(/^Value error, /, "");
      const travel = travelRefusal(msg);
      if (travel) msg = travel; // said on the amplitude, the field the operator types
      const named = travel ? this.fields.get(AMPLITUDE) : this.fields.get(loc) || [...this.fields.values()].find((e) => msg.startsWith(e.f.path));
      if (named) {
        markField(named, msg);
        this.reveal(named);
      } else {
        loose.push(loc ? `${loc}: ${msg}` : msg);
      }
    }
    this.formError.textContent = loose.length ? `refused: ${loose.join("; ")}` : items.length ? "refused by the server (see the fields)" : fallback || "";
  }

  setValue(path, value) {
    const entry = this.fields.get(path);
    if (!entry) return;
    if (entry.f.kind === "numbermap") {
      entry.input.value = Object.entries(value || {}).map(([k, v]) => `${k}=${v}`).join(", ");
    } else {
      entry.input.value = value === null || value === undefined ? "" : String(value);
    }
    if (path === TRAVEL) this.updateAmplitudeHint();
    this.check(entry);
  }

  setDisabled(disabled) {
    this.container.disabled = disabled;
  }
}

function setPath(obj, path, value) {
  const parts = path.split(".");
  let node = obj;
  for (const p of parts.slice(0, -1)) {
    if (typeof node[p] !== "object" || node[p] === null) node[p] = {};
    node = node[p];
  }
  node[parts[parts.length - 1]] = value;
}
