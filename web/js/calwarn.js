// The calibration warning banner: a standard run started although this rig's verification or
// calibration is overdue or failed (HFRR_CALIBRATION_POLICY=warn), told by the websocket's
// `calibration_warning` message (or, for a page opened later, the lab status). It stays until
// dismissed or the next warned start replaces it.

import { getJSON } from "./api.js";
import { el } from "./format.js";

export class CalibrationBanner {
  /** `anchor`: the element the banner is placed after (the notice line). */
  constructor(anchor) {
    this.node = el("section", { id: "calibration-banner", class: "calibration-banner", role: "alert", hidden: true });
    anchor.after(this.node);
  }

  /** Show the message `{run_id, warnings, policy}` in plain words. */
  show(msg) {
    this.shown = (this.shown || 0) + 1;
    const problems = msg.warnings || [];
    const run = msg.run_id ? `Run ${msg.run_id} started` : "This run started";
    this.node.replaceChildren(
      el(
        "div",
        {},
        el("strong", { text: "Calibration warning: " }),
        `${run} although this rig is not fully verified or calibrated. `,
        // one line on the dashboard (the plots stay in view); the list opens on a click
        el(
          "details",
          { class: "calibration-details" },
          el("summary", { text: `${problems.length} ${problems.length === 1 ? "problem" : "problems"}: ${sentence(problems[0] || "")}` }),
          el("ul", {}, ...problems.map((p) => el("li", { text: sentence(p) }))),
          el("span", { class: "muted", text: "Its result may not be accepted under the standard. Record the missing calibration or verification on the Lab page to clear this." }),
        ),
      ),
      el("button", { type: "button", class: "calibration-dismiss", text: "Dismiss", onclick: () => this.hide() }),
    );
    this.node.dataset.run = msg.run_id || "";
    this.node.hidden = false;
  }

  hide() {
    this.node.hidden = true;
  }

  /** A new run started: a banner about an earlier run goes (a warned start sends its own). */
  onRun(run) {
    if (run) this.runId = run.run_id;
    if (run && this.node.dataset.run && run.run_id !== this.node.dataset.run) this.hide();
  }

  /** On (re)connecting (`hello`): a page opened after the warned start asks the lab status
   * (GET /api/lab: this rig's warnings of its last start) and shows them for its run. */
  async recall(rigId, run) {
    if (!run || !rigId || this.node.dataset.run === run.run_id) return;
    const before = this.shown || 0;
    const got = await getJSON("/api/lab");
    // a newer warning or another run came while asking: the answer is about an older run
    if ((this.shown || 0) !== before || (this.runId && this.runId !== run.run_id)) return;
    const rig = got.ok ? (got.data.rigs || []).find((r) => r.rig_id === rigId) : null;
    if (rig && rig.run_id === run.run_id && (rig.start_warnings || []).length) {
      this.show({ run_id: run.run_id, warnings: rig.start_warnings });
    }
  }
}

/** "load calibration overdue since 2025-02-01 (cal-…)" -> "Load calibration overdue since 2025-02-01 (cal-…)." */
function sentence(text) {
  const t = String(text).trim();
  return t ? `${t[0].toUpperCase()}${t.slice(1)}${t.endsWith(".") ? "" : "."}` : t;
}
