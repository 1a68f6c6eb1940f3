// Link and rig health, rig state, run progress, latest readouts and the trip banner.
//
// Health, most severe first: "disconnected" (socket closed, reconnecting with backoff),
// "unauthorised" (the server refused the socket: log in), "stale" (open, but no heartbeat
// for more than 3 s), "tripped" (a trip is latched), "fault" (the rig link or the control
// worker is down), "connected".
//
// While the server is not heard from (disconnected, stale, unauthorised) the header's state,
// phase, elapsed and time left are the last known ones: they are greyed and say how long ago
// they were seen. The rig's pace (overruns), link counters and the live pages dropped for
// slow screens are in the Diagnostics panel, in words; the header only points to it.

import { duration, el, num, reasonText, unitOf, when, withUnit, words } from "./format.js";
import { diagnosticsRows } from "./diagnostics.js";
import { summaryBlock } from "./summary.js";

const $ = (id) => document.getElementById(id);
const ACTIVE = new Set(["heating", "stabilising", "starting", "running"]);
const UNHEARD = new Set(["disconnected", "stale", "unauthorised"]);
const LAST_KNOWN = ["rig-state", "hdr-phase", "hdr-elapsed", "hdr-remaining", "phase"];
const PHASES = {
  heating: "heating the bath",
  stabilising: "stabilising (bath in band)",
  starting: "running (soft ramp)",
  running: "running",
};

export class StatusPanel {
  constructor() {
    this.link = { phase: "connecting" };
    this.rigHealth = null;
    this.state = null; // StateInfo
    this.run = null; // RunInfo
    this.latest = null; // cycle metrics
    this.trip = null;
    this.offlineSince = null;
    this.noticeTimer = null;
    this.ackButton = $("ack-button");
    this.slowSource = null; // () => the newest slow row (the live plots keep it)
    this.leftAt = null; // {left: s, at: ms}: the run's time_left_s when it arrived
    this.summaryKey = "";
    this.lastSeenAt = null; // Date.now() of the server's last hello, state, cycle or heartbeat
    this.rigKind = null; // "sim" or "serial" (from the hello)
    this.diagKey = "";
  }

  seen() {
    this.lastSeenAt = Date.now();
  }

  get stateName() {
    return this.state ? this.state.state : "unknown";
  }

  get active() {
    return ACTIVE.has(this.stateName);
  }

  setLink(status) {
    const wasOpen = this.link.phase === "open";
    this.link = status;
    if (status.phase !== "open" && status.everConnected && this.offlineSince === null && (wasOpen || status.phase === "closed")) {
      this.offlineSince = Date.now();
    }
    if (status.reconnected) {
      const away = this.offlineSince ? (Date.now() - this.offlineSince) / 1000 : null;
      this.notice(`Reconnected to the server at ${new Date().toLocaleTimeString(undefined, { hour12: false })}${away ? ` after ${away.toFixed(1)} s offline` : ""}.`, "ok", 10000);
      this.offlineSince = null;
    } else if (status.phase !== "open" && this.offlineSince !== null) {
      const next = status.retryInMs !== null ? `, next try in ${(status.retryInMs / 1000).toFixed(1)} s` : "";
      this.notice(
        `Connection to the server lost at ${new Date(this.offlineSince).toLocaleTimeString(undefined, { hour12: false })}: reconnecting by itself (attempt ${status.tryNumber}${next}). The plots resume when it is back.`,
        "warn",
      );
    }
    this.renderHealth();
  }

  hideNotice() {
    clearTimeout(this.noticeTimer);
    $("notice").hidden = true;
  }

  notice(text, kind, hideAfterMs) {
    const box = $("notice");
    box.textContent = text;
    box.dataset.kind = kind;
    box.hidden = false;
    clearTimeout(this.noticeTimer);
    if (hideAfterMs) this.noticeTimer = setTimeout(() => (box.hidden = true), hideAfterMs);
  }

  onHello(msg) {
    this.seen();
    this.rigKind = msg.rig ? msg.rig.kind : null;
    this.rigHealth = msg.rig ? msg.rig.health : null;
    this.latest = msg.latest || null;
    this.setState(msg.state, msg.run);
  }

  onHeartbeat(msg) {
    this.seen();
    this.rigHealth = { ...msg.health, dropped_pages: msg.dropped_pages };
    this.renderHealth();
  }

  setState(state, run) {
    this.seen();
    this.state = state;
    if (run !== undefined) this.run = run;
    if (state && state.state === "tripped") {
      this.setTrip({ reason: state.reason, values: state.values, run_id: state.run_id });
    } else if (state && state.state !== "tripped") {
      this.setTrip(null);
    }
    if (state && (state.state === "starting" || state.state === "heating")) this.latest = null;
    const left = this.run && typeof this.run.time_left_s === "number" ? this.run.time_left_s : null;
    this.leftAt = left === null ? null : { left, at: performance.now() };
    this.renderState();
    this.renderSummary();
    this.renderHealth();
    this.renderProgress();
  }

  onCycle(msg) {
    this.seen();
    this.latest = msg.metrics;
  }

  setTrip(trip) {
    this.trip = trip;
    const banner = $("trip-banner");
    banner.hidden = !trip;
    document.body.classList.toggle("tripped", Boolean(trip));
    if (!trip) return;
    $("trip-reason").textContent = reasonText(trip.reason, trip.values) || "unknown";
    const action = document.getElementById("action-message");
    if (action) action.textContent = "";
    $("trip-run").textContent = trip.run_id ? `run ${trip.run_id}` : "";
    const dl = $("trip-values");
    dl.replaceChildren();
    for (const [k, v] of Object.entries(trip.values || {})) {
      const name = words(k);
      dl.append(el("div", {}, el("dt", { text: name.charAt(0).toUpperCase() + name.slice(1) }), el("dd", { text: typeof v === "number" ? withUnit(v, unitOf(k), 5) : String(v) })));
    }
  }

  health() {
    const l = this.link;
    if (l.phase !== "open") {
      if (l.phase === "idle") return ["unauthorised", "not connected: log in"];
      if (l.closeCode === 1008) return ["unauthorised", `not authorised: ${l.closeReason || "log in"}`];
      if (l.phase === "connecting") return ["disconnected", l.everConnected ? `reconnecting (attempt ${l.tryNumber})…` : "connecting…"];
      const next = l.retryInMs !== null && l.retryInMs !== undefined ? ` in ${(l.retryInMs / 1000).toFixed(1)} s` : "";
      return ["disconnected", `disconnected: reconnecting${next} (attempt ${l.tryNumber})`];
    }
    if (l.stale) return ["stale", `stale: no heartbeat for ${(l.heartbeatAgeMs / 1000).toFixed(1)} s`];
    if (this.stateName === "tripped") return ["tripped", `tripped: ${reasonText(this.state.reason, this.state.values)}`];
    const h = this.rigHealth;
    if (h && (h.worker_alive === false || h.link_ok === false || h.connected === false)) {
      const what = h.worker_alive === false ? "control worker stopped" : "rig link down";
      return ["fault", `connected, ${what}`];
    }
    return ["connected", "connected"];
  }

  renderHealth() {
    const [kind, text] = this.health();
    const box = $("health");
    box.dataset.health = kind;
    document.body.dataset.health = kind;
    $("health-text").textContent = text;
    const h = this.rigHealth;
    const l = this.link;
    const parts = [];
    const unheard = UNHEARD.has(kind) && this.lastSeenAt !== null;
    if (l.phase === "open" && l.heartbeatAgeMs !== null && l.heartbeatAgeMs !== undefined) {
      parts.push(`heartbeat ${(l.heartbeatAgeMs / 1000).toFixed(1)} s ago`);
    }
    if (h) {
      const rig = [`rig ${h.connected ? "connected" : "not connected"}`, h.driving ? "driving" : null].filter(Boolean).join(" · ");
      parts.push(unheard ? `last known: ${rig}` : rig);
    }
    const detail = $("link-detail");
    const notes = h ? (h.overruns || 0) + (h.dropped_pages || 0) : 0;
    const line = parts.join(" · ");
    if (detail.dataset.text !== line || detail.dataset.notes !== String(notes)) {
      detail.dataset.text = line;
      detail.dataset.notes = String(notes);
      const link = notes ? el("a", { href: "#diagnostics", id: "diag-link", text: "see Diagnostics", onclick: () => this.openDiagnostics() }) : null;
      detail.replaceChildren(line, link ? " · " : "", link || "");
    }
    this.renderLastKnown(unheard);
    this.renderDiagnostics();
  }

  openDiagnostics() {
    const box = document.getElementById("diagnostics-details");
    if (box) box.open = true;
  }

  /** Grey the header's state and run figures with their age while the server is unheard. */
  renderLastKnown(unheard) {
    const box = $("rig-state");
    let age = document.getElementById("rig-state-age");
    if (!age) {
      age = el("span", { id: "rig-state-age", class: "state-age" });
      box.append(age);
    }
    const secs = unheard ? Math.max(0, Math.round((Date.now() - this.lastSeenAt) / 1000)) : null;
    const text = unheard ? ` · last seen ${secs < 90 ? `${secs} s` : duration(secs)} ago` : "";
    if (age.textContent !== text) age.textContent = text;
    box.title = unheard ? "the last state the server reported; it is not answering now" : "";
    for (const id of LAST_KNOWN) {
      const node = document.getElementById(id);
      if (!node || (node.dataset.lastKnown === "true") === unheard) continue;
      if (unheard) node.dataset.lastKnown = "true";
      else delete node.dataset.lastKnown;
      node.style.opacity = unheard ? "0.55" : "";
      node.style.filter = unheard ? "grayscale(1)" : "";
    }
  }

  /** The Diagnostics panel: what each count means, rewritten only when a value changed. */
  renderDiagnostics() {
    const list = document.getElementById("diag-list");
    if (!list) return;
    const rows = diagnosticsRows(this.rigKind, this.rigHealth, this.link);
    const key = JSON.stringify(rows.map((r) => [r.key, r.value]));
    if (key === this.diagKey) return;
    this.diagKey = key;
    list.replaceChildren(
      ...rows.map((r) =>
        el(
          "div",
          { dataset: { key: r.key, value: String(r.count ?? "") }, class: r.count ? "diag-row diag-nonzero" : "diag-row" },
          el("dt", { text: r.label }),
          el("dd", {}, el("b", { class: "mono diag-value", text: r.value }), el("span", { class: "diag-means", text: ` ${r.means}` })),
        ),
      ),
    );
    const badge = document.getElementById("diag-badge");
    const n = rows.filter((r) => r.count).length;
    if (badge) badge.textContent = n ? `${n} to look at` : "all clear";
  }

  renderState() {
    const s = this.stateName;
    $("rig-state").dataset.state = s;
    $("rig-state-text").textContent = s;
    $("run-id").textContent = this.run ? this.run.run_id : "";
    const out = $("run-outcome");
    const st = this.state;
    if (st && !ACTIVE.has(s) && s !== "idle" && this.run) {
      const by = st.by ? ` by ${st.by}` : "";
      // the reason's sentence usually names the ending ("Completed: …"); else say it first
      const why = reasonText(st.reason, st.values);
      const lead = why.toLowerCase().startsWith(s) ? "" : `${s[0].toUpperCase()}${s.slice(1)}: `;
      out.textContent = `${lead}${why}${by} at ${when(st.at)}`;
      out.dataset.state = s;
    } else if (ACTIVE.has(s)) {
      out.textContent = `${s}${st && st.by ? `, started by ${st.by}` : ""}`;
      out.dataset.state = s;
    } else {
      out.textContent = "";
    }
  }

  /** Progress and readouts (called once per drawn frame, so the DOM is written ≤ 20/s). */
  renderProgress() {
    const run = this.run;
    let elapsed = null;
    let total = null;
    if (run) {
      total = run.duration_s;
      elapsed = this.active && this.latest && this.latest.t_s !== undefined ? Math.max(this.latest.t_s, run.elapsed_s || 0) : run.elapsed_s;
    }
    const pct = total ? Math.min(100, Math.max(0, (100 * (elapsed || 0)) / total)) : 0;
    $("progress-bar").style.width = `${pct.toFixed(1)}%`;
    $("progress-bar").dataset.state = this.stateName;
    $("progress-pct").textContent = `${pct.toFixed(pct < 10 ? 1 : 0)} %`;
    $("elapsed").textContent = run ? duration(this.inMotion ? elapsed : 0) : "—";
    $("remaining").textContent = this.remainingText(total, elapsed);
    const phase = $("phase");
    const s = this.stateName;
    const text = PHASES[s] || (run ? s : "—");
    if (phase.textContent !== text) phase.textContent = text;
    phase.dataset.phase = s;
    $("hdr-phase").textContent = text;
    $("hdr-elapsed").textContent = $("elapsed").textContent;
    $("hdr-remaining").textContent = $("remaining").textContent;
    this.renderReadouts();
  }

  get inMotion() {
    return this.stateName === "starting" || this.stateName === "running" || !this.active;
  }

  /** Time left: unknown while heating; settle time left + duration while stabilising. */
  remainingText(total, elapsed) {
    if (!this.run) return "—";
    const s = this.stateName;
    if (s === "heating") return "unknown (heating)";
    if (s === "stabilising") {
      if (!this.leftAt) return "—";
      const left = this.leftAt.left - (performance.now() - this.leftAt.at) / 1000;
      return `${duration(Math.max(total, left))} (settling)`;
    }
    return this.active ? duration(Math.max(0, total - (elapsed || 0))) : duration(0);
  }

  /** The end-of-test summary under the readouts, once the run has ended. */
  renderSummary() {
    const box = $("run-summary");
    const run = this.run;
    const ended = run && run.summary && !this.active;
    const key = ended ? `${run.run_id}|${JSON.stringify(run.summary)}` : "";
    if (key === this.summaryKey) return;
    this.summaryKey = key;
    box.hidden = !ended;
    if (ended) box.replaceChildren(el("h3", { text: "End-of-test summary" }), summaryBlock(run.summary, "run-summary-figures"));
  }

  renderReadouts() {
    const m = this.latest || {};
    const put = (id, value, text) => {
      const node = $(id);
      const v = value === undefined || value === null ? "" : String(value);
      if (node.dataset.value !== v) node.dataset.value = v;
      if (node.textContent !== text) node.textContent = text; // touch the DOM only on a change
    };
    const err = m.target_um > 0 ? (m.amplitude_um / m.target_um - 1) * 100 : null;
    const fixed = (v, digits, unit) => (typeof v === "number" && Number.isFinite(v) ? `${v.toFixed(digits)}${unit ? ` ${unit}` : ""}` : "—");
    put("latest-amplitude", m.amplitude_um, fixed(m.amplitude_um, 2, "µm"));
    put("latest-target", m.target_um, fixed(m.target_um, 2, "µm"));
    put("latest-error", err, err === null ? "—" : `${err >= 0 ? "+" : ""}${err.toFixed(3)} %`);
    $("latest-error").dataset.inBand = err !== null && Math.abs(err) <= 1 ? "true" : "false";
    put("latest-offset", m.offset_um, fixed(m.offset_um, 3, "µm"));
    put("latest-mu", m.friction_coefficient, fixed(m.friction_coefficient, 4, ""));
    put("latest-thd", m.thd, fixed(m.thd === undefined ? undefined : m.thd * 100, 2, "%"));
    put("latest-load", m.normal_force_n, fixed(m.normal_force_n, 3, "N"));
    put("latest-voltage", m.peak_voltage_v, fixed(m.peak_voltage_v, 2, "V"));
    put("latest-film", m.film_pct, fixed(m.film_pct, 1, "%"));
    const slow = (this.slowSource && this.slowSource()) || {};
    const spec = this.run && this.run.spec ? this.run.spec : {};
    const sp = typeof spec.fluid_temperature_c === "number" ? spec.fluid_temperature_c : null;
    const band = spec.temperature_band_c || 2;
    const fluid = slow.fluid_temperature_c;
    put("latest-fluid", fluid, fixed(fluid, 2, "°C"));
    put("latest-setpoint", sp, sp === null ? (this.run ? "heater off" : "—") : `${sp.toFixed(1)} ± ${band} °C`);
    const inBand = sp !== null && typeof fluid === "number" && Math.abs(fluid - sp) <= band;
    $("latest-fluid").dataset.inBand = String(inBand);
    put("latest-duty", slow.heater_duty, fixed(typeof slow.heater_duty === "number" ? slow.heater_duty * 100 : undefined, 0, "%"));
    const air = fixed(slow.ambient_temperature_c, 1, "°C");
    const rh = fixed(slow.ambient_rh_pct, 0, "%");
    put("latest-ambient", slow.ambient_temperature_c, air === "—" ? "—" : `${air} · ${rh} RH`);
  }
}
