// The calibration warning banner: a standard run started although this rig's verification or
// calibration is overdue or failed (HFRR_CALIBRATION_POLICY=warn), told by the websocket's
// `calibration_warning` message. It stays until dismissed or the next warned start replaces it.

import { el } from "./format.js";

export class CalibrationBanner {
  /** `anchor`: the element the banner is placed after (the notice line). */
  constructor(anchor) {
    this.node = el("section", { id: "calibration-banner", class: "calibration-banner", role: "alert", hidden: true });
    anchor.after(this.node);
  }

  /** Show the message `{run_id, warnings, policy}` in plain words. */
  show(msg) {
    const problems = msg.warnings || [];
    const run = msg.run_id ? `Run ${msg.run_id} started` : "This run started";
    this.node.replaceChildren(
      el(
        "div",
        {},
        el("strong", { text: "Calibration warning: " }),
        `${run} although this rig is not fully verified or calibrated. `,
        el("ul", {}, ...problems.map((p) => el("li", { text: sentence(p) }))),
        el("span", { class: "muted", text: "Its result may not be accepted under the standard. Record the missing calibration or verification on the Lab page to clear this." }),
      ),
      el("button", { type: "button", class: "calibration-dismiss", text: "Dismiss", onclick: () => this.hide() }),
    );
    this.node.dataset.run = msg.run_id || "";
    this.node.hidden = false;
  }

  hide() {
    this.node.hidden = true;
  }
}

/** "load calibration overdue since 2025-02-01 (cal-…)" -> "Load calibration overdue since 2025-02-01 (cal-…)." */
function sentence(text) {
  const t = String(text).trim();
  return t ? `${t[0].toUpperCase()}${t.slice(1)}${t.endsWith(".") ? "" : "."}` : t;
}
