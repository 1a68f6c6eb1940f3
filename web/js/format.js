// Units from field names (the project's convention: the unit is the name's suffix), labels and
// number / time formatting shared by the panels.

const SUFFIX_UNITS = [
  ["_hz", "Hz"],
  ["_um", "µm"],
  ["_mm", "mm"],
  ["_n", "N"],
  ["_s", "s"],
  ["_v", "V"],
  ["_pct", "%"],
  ["_c", "°C"],
  ["_ml", "mL"],
  ["_kpa", "kPa"],
];

/** Unit of a field: from its name's suffix, else from a description ending in ", unit". */
export function unitOf(name, description) {
  for (const [suffix, unit] of SUFFIX_UNITS) {
    if (name.endsWith(suffix)) return unit;
  }
  if (description) {
    const m = /,\s*([^\s,]{1,6})\s*$/.exec(description);
    if (m && m[1] !== "-") return m[1]; // "-" marks a dimensionless number
  }
  return "";
}

/** "travel_limit_um" -> "Travel limit". */
export function labelOf(name) {
  let base = name;
  for (const [suffix] of SUFFIX_UNITS) {
    if (base.endsWith(suffix)) {
      base = base.slice(0, -suffix.length);
      break;
    }
  }
  const words = base.replace(/_/g, " ").trim();
  return words.charAt(0).toUpperCase() + words.slice(1);
}

/** A number with `digits` significant digits, no exponent for everyday magnitudes. */
export function num(v, digits = 4) {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  if (typeof v !== "number") return String(v);
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e6 || a < 1e-4) return v.toExponential(digits - 1);
  return Number(v.toPrecision(digits)).toString();
}

export function withUnit(v, unit, digits = 4) {
  const s = num(v, digits);
  return s === "—" || !unit ? s : `${s} ${unit}`;
}

/** Seconds as h:mm:ss (or m:ss.s under a minute and a half). */
export function duration(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "—";
  const neg = s < 0;
  let t = Math.abs(s);
  if (t < 90) return `${neg ? "-" : ""}${t.toFixed(1)} s`;
  const h = Math.floor(t / 3600);
  t -= h * 3600;
  const m = Math.floor(t / 60);
  const sec = Math.floor(t - m * 60);
  const mm = String(m).padStart(2, "0");
  const ss = String(sec).padStart(2, "0");
  return `${neg ? "-" : ""}${h}:${mm}:${ss}`;
}

/** A unix time (s) or ISO string as a local date-time. */
export function when(t) {
  if (t === null || t === undefined || t === "") return "—";
  const d = typeof t === "number" ? new Date(t * 1000) : new Date(t);
  if (Number.isNaN(d.getTime())) return String(t);
  return d.toLocaleString(undefined, { hour12: false });
}

/** "fluid temperature 60 °C, …" for a values dict, the keys in words, units from the keys. */
export function valuesText(values) {
  return Object.entries(values || {})
    .map(([k, v]) => `${words(k)} ${typeof v === "number" ? withUnit(v, unitOf(k)) : String(v)}`)
    .join(", ");
}

/** Show a form field's inline message ("" clears it): an entry is {row, input, error}. */
export function markField(entry, message) {
  entry.error.textContent = message;
  entry.input.setAttribute("aria-invalid", message ? "true" : "false");
  entry.row.classList.toggle("invalid", Boolean(message));
}

/** Make an element: el("td", {class: "x", text: "hi"}, child, …). */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "text") node.textContent = v;
    else if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

// Reasons in words: the same templates as server/reports/words.py (reason_text).
function n(v, key, unit = "", digits = 4) {
  const x = v[key];
  if (typeof x !== "number" || !Number.isFinite(x)) return "?";
  const text = Number(x.toPrecision(digits)).toString();
  return unit ? `${text} ${unit}` : text;
}

const REASONS = {
  travel: (v) => `Travel limit: ${n({ p: typeof v.position_um === "number" ? Math.abs(v.position_um) : v.position_um }, "p", "µm")} reached, limit ${n(v, "limit_um", "µm")}`,
  voltage: (v) =>
    "voltage_amplitude_v" in v
      ? `Drive voltage: ${n(v, "voltage_amplitude_v", "V")} asked, above the ${n(v, "bus_voltage_v", "V")} supply`
      : `Drive voltage at the ${n(v, "bus_voltage_v", "V")} supply limit for ${n(v, "at_bus_for_s", "s", 3)}, allowed ${n(v, "dwell_s", "s", 3)}`,
  link_lost: (v) =>
    v.connected === false
      ? "Rig link lost: the rig is not connected"
      : "no_samples_for_s" in v
        ? `Rig link lost: no samples for ${n(v, "no_samples_for_s", "s", 3)}`
        : `Rig link lost: last sample ${n(v, "last_sample_age_s", "s", 3)} old`,
  amplitude_band: (v) => `Amplitude out of band: ${n(v, "amplitude_um", "µm")} against ${n(v, "target_um", "µm")} ± ${n(v, "band_pct", "%")} for ${n(v, "outside_for_s", "s", 3)}`,
  friction_spike: (v) => `Friction spike: coefficient ${n(v, "friction_coefficient", "", 3)}, limit ${n(v, "spike", "", 3)}`,
  friction_cutoff: (v) => `Friction cut-off: coefficient ${n(v, "friction_coefficient", "", 3)} above ${n(v, "limit", "", 3)} for ${n(v, "above_for_s", "s", 3)}`,
  non_finite: (v) => `Invalid reading: ${v.column || "?"} is not a number`,
  temperature_sensor: (v) => ("no_slow_rows_for_s" in v ? "Temperature sensor fault: no readings" : `Temperature sensor fault: reading ${n(v, "fluid_temperature_c", "°C")}`),
  over_temperature: (v) => `Over-temperature: fluid at ${n(v, "fluid_temperature_c", "°C")}, limit ${n(v, "limit_c", "°C")}`,
  heater_fault: (v) => `Heater fault: fluid at ${n(v, "fluid_temperature_c", "°C")} does not follow the heater`,
  temperature_band: (v) => `Fluid temperature out of band: ${n(v, "fluid_temperature_c", "°C")} against ${n(v, "setpoint_c", "°C")} ± ${n(v, "band_c", "°C")}`,
  duration_reached: () => "Completed: the test ran its full duration",
  operator_stop: () => "Stopped by the operator",
  operator_abort: () => "Aborted by the operator",
  software_error: (v) => `Software error: ${v.error || ""}`.replace(/[: ]+$/, ""),
  storage_error: (v) => `Storage error: ${v.error || ""}`.replace(/[: ]+$/, ""),
  start_failed: (v) => `Start failed: ${v.error || ""}`.replace(/[: ]+$/, ""),
  start: () => "Started",
  ramp_done: () => "Drive ramp done, running",
  bath_stable: () => "Bath stable, motion started",
  in_band: () => "Bath in band, stabilising",
  left_band: () => "Bath left its band, heating again",
  acknowledged: () => "Trip acknowledged",
};

/** Names a person reads for the field and figure keys the server sends. */
const WORDS = {
  frequency_hz: "frequency",
  amplitude_um: "amplitude",
  normal_force_n: "normal force",
  duration_s: "duration",
  fluid_temperature_c: "fluid temperature",
  fluid_volume_ml: "fluid volume",
  travel_limit_um: "travel limit",
  friction_coefficient: "friction coefficient",
  friction_mu_limit: "friction cut-off",
  friction_mu_hold_s: "friction cut-off hold time",
  friction_mu_spike: "friction spike limit",
  above_for_s: "time above",
  rel_amplitude_error: "amplitude error",
  sample_label: "sample",
  specimen_label: "specimen",
  specimen_ball: "ball",
  specimen_disc: "disc",
  recipe_condition: "recipe condition",
  thd: "THD",
  mwsd_um: "MWSD",
};

const CONTROLLERS = { dac: "DAC", pi: "PI", pr: "PR", "open-loop": "open loop", off: "off" };

/** A controller kind ("dac", "open-loop") as its name ("DAC", "open loop"). */
export function controllerText(kind) {
  return CONTROLLERS[kind] || String(kind || "");
}

/** A key ("fluid_temperature_c") as words ("fluid temperature"). */
export function words(key) {
  if (WORDS[key]) return WORDS[key];
  return labelOf(String(key)).toLowerCase();
}

/** A server sentence with snake_case keys in it ("frequency_hz: no sample …", "not checked:
 * amplitude_um, fluid_volume_ml") with each key said in words. */
export function plainText(text) {
  return String(text || "").replace(/\b[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b/g, (k) => words(k));
}

/** A reason code ("travel", "friction_cutoff", …) and its values as a sentence. */
export function reasonText(reason, values) {
  if (!reason) return "";
  const t = REASONS[reason];
  if (!t) {
    const words = reason.replace(/_/g, " ");
    return words.charAt(0).toUpperCase() + words.slice(1);
  }
  return t(values || {});
}
