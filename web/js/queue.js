// The test queue (GET /api/queue): the running item, the waiting ones in order and the last
// finished ones; pause / resume, move up / down (POST /api/queue/reorder with every waiting
// id in the new order), remove, and "specimens mounted" (confirm) for an item awaiting the
// operator. Adding comes from the test form (main.js: add()).
//
// * Live over the websocket: every change on the server (from any screen, the CLI or the
//   runner starting and finishing items) arrives as a "queue" message with the whole
//   snapshot (main.js calls onMessage()); there is no polling. GET /api/queue is asked once
//   on login and after each (re)connection (the hello), to catch up. Every snapshot carries
//   the queue's revision: one older than the one shown is dropped, so a late reply never
//   undoes a newer change.
// * The DOM is rebuilt only when something shown changed, and stays bounded whatever the
//   server keeps: at most MAX_WAITING waiting and MAX_FINISHED finished items (newest first).
// * Changes are the operator's: for a viewer every control is disabled, and the actions
//   refuse before sending anything even if a control is enabled by hand.

import { api } from "./api.js";
import { controllerText, duration, el, num } from "./format.js";

const MAX_WAITING = 100;
const MAX_FINISHED = 10;
const WAITING = new Set(["queued", "awaiting_operator", "confirmed"]);
const FINISHED = new Set(["done", "interrupted"]);
const STATUS_TEXT = {
  queued: "queued",
  awaiting_operator: "awaiting operator",
  confirmed: "confirmed",
  running: "running",
  done: "done",
  interrupted: "interrupted",
  removed: "removed",
};

const $ = (id) => document.getElementById(id);

/** "DAC · 50 Hz / 200 µm / 6 N · 2.0 s" for a TestSpec. */
export function specSummary(spec) {
  const s = spec || {};
  const set = [
    s.frequency_hz !== undefined ? `${num(s.frequency_hz)} Hz` : null,
    s.amplitude_um !== undefined ? `${num(s.amplitude_um)} µm` : null,
    s.normal_force_n !== undefined ? `${num(s.normal_force_n)} N` : null,
  ].filter(Boolean);
  return [controllerText(s.controller), set.join(" / "), s.duration_s !== undefined ? duration(s.duration_s) : null].filter(Boolean).join(" · ");
}

/** Unix seconds from a run id's UTC stamp ("sim-1-20261212T190152-d69ce3"), else null. */
function runStamp(runId) {
  const m = /(\d{4})(\d{2})(\d{2})T(\d{2})(\d{2})(\d{2})/.exec(runId || "");
  return m ? Date.UTC(+m[1], +m[2] - 1, +m[3], +m[4], +m[5], +m[6]) / 1000 : null;
}

/** Finished items, newest first: by the run's start (its id), else when queued; then position. */
function newestFirst(a, b) {
  const ta = runStamp(a.run_id) ?? a.created_at ?? 0;
  const tb = runStamp(b.run_id) ?? b.created_at ?? 0;
  return tb - ta || b.position - a.position;
}

export class QueuePanel {
  /** onOpenRun(runId): show that run (history view). */
  constructor({ onOpenRun } = {}) {
    this.onOpenRun = onOpenRun || (() => {});
    this.panel = $("queue-panel");
    this.list = $("queue-list");
    this.doneList = $("queue-done");
    this.doneTitle = $("queue-done-title");
    this.pauseButton = $("queue-pause");
    this.message = $("queue-message");
    this.operator = false;
    this.snapshot = null;
    this.seq = 0; // requests issued
    this.applied = 0; // seq of the reply shown
    this.revision = -1; // revision of the snapshot shown
    this.inflight = false;
    this.again = false;
    this.busy = false; // a change is on its way
    this.key = "";
    this.pauseButton.addEventListener("click", () => this.togglePause());
    for (const list of [this.list, this.doneList]) list.addEventListener("click", (ev) => this.onClick(ev));
  }

  setOperator(op) {
    this.operator = op;
    this.render();
  }

  /** Fetch the queue once (login); later changes come over the websocket. */
  start() {
    this.refresh();
  }

  stop() {
    this.revision = -1; // a new login starts afresh
  }

  /** A websocket "queue" message's snapshot. */
  onMessage(snapshot) {
    this.apply({ ok: true, status: 200, data: snapshot }, this.seq);
  }

  /** Fetch the queue; a call while one is in flight makes it fetch once more at the end. */
  async refresh() {
    if (this.inflight) {
      this.again = true;
      return;
    }
    this.inflight = true;
    try {
      do {
        this.again = false;
        const seq = ++this.seq;
        this.apply(await api.queue(), seq);
      } while (this.again);
    } finally {
      this.inflight = false;
    }
  }

  apply(res, seq) {
    const revisioned = res.ok && res.data && typeof res.data.revision === "number";
    if (!revisioned && seq < this.applied) return; // a newer reply is already shown
    if (!res.ok) {
      if (res.status === 404 || res.status === 503) {
        this.panel.dataset.queue = "unavailable";
        this.snapshot = null;
        this.key = "";
        this.list.replaceChildren(el("li", { class: "muted", text: `queue not available on this server (${res.message})` }));
        this.doneList.replaceChildren();
        this.doneTitle.hidden = true;
      } else if (res.status !== 401) {
        this.note(`queue: ${res.message}`, "error");
      }
      return;
    }
    if (!res.data || !Array.isArray(res.data.items)) return;
    const rev = typeof res.data.revision === "number" ? res.data.revision : null;
    if (rev !== null && rev < this.revision) return; // older than the snapshot shown
    if (rev !== null) this.revision = rev;
    this.applied = Math.max(this.applied, seq);
    this.panel.dataset.queue = "available";
    this.snapshot = res.data;
    this.render();
  }

  note(text, kind = "info") {
    this.message.textContent = text;
    this.message.dataset.kind = kind;
  }

  /** A change: refused for a viewer, one at a time; the reply's snapshot is shown. */
  async act(name, call) {
    if (!this.operator) {
      this.note("only the operator can change the queue", "error");
      return null;
    }
    if (this.busy) return null;
    this.busy = true;
    this.render();
    const seq = ++this.seq;
    try {
      const res = await call();
      if (res.ok) {
        this.note(`${name}: ok`, "ok");
        this.apply(res, seq); // the runner's answer (started, awaiting) comes as a message
      } else {
        this.note(`${name} refused: ${res.message}`, "error");
        this.refresh();
      }
      return res;
    } finally {
      this.busy = false;
      this.render();
    }
  }

  /** Queue requests ({spec} or {recipe, condition, ...}, or a list); the reply for the caller. */
  add(requests) {
    return this.act("add to queue", () => api.enqueue(requests));
  }

  togglePause() {
    if (!this.snapshot) return null;
    return this.snapshot.paused ? this.act("resume queue", api.resumeQueue) : this.act("pause queue", api.pauseQueue);
  }

  parts() {
    const items = (this.snapshot && this.snapshot.items) || [];
    const current = this.snapshot && this.snapshot.current;
    const running = items.filter((i) => i.status === "running" || (current && i.id === current && !FINISHED.has(i.status)));
    const waiting = items.filter((i) => WAITING.has(i.status) && !running.includes(i)).sort((a, b) => a.position - b.position);
    const finished = items.filter((i) => FINISHED.has(i.status)).sort(newestFirst);
    return { running, waiting, finished };
  }

  move(id, delta) {
    const ids = this.parts().waiting.map((i) => i.id);
    const k = ids.indexOf(id);
    const j = k + delta;
    if (k < 0 || j < 0 || j >= ids.length) return null;
    [ids[k], ids[j]] = [ids[j], ids[k]];
    return this.act(delta < 0 ? "move up" : "move down", () => api.reorderQueue(ids));
  }

  onClick(ev) {
    const link = ev.target.closest("a.q-run");
    if (link) {
      ev.preventDefault();
      this.onOpenRun(link.dataset.runId);
      return;
    }
    const button = ev.target.closest("button[data-action]");
    if (!button) return;
    const id = button.closest("li[data-id]").dataset.id;
    const action = button.dataset.action;
    if (action === "up") this.move(id, -1);
    else if (action === "down") this.move(id, +1);
    else if (action === "remove") this.act("remove", () => api.removeQueued(id));
    else if (action === "confirm") this.act("specimens mounted", () => api.confirmQueued(id));
  }

  render() {
    const snap = this.snapshot;
    const op = this.operator;
    this.pauseButton.disabled = !op || this.busy || !snap;
    if (!snap) return;
    const { running, waiting, finished } = this.parts();
    const key = JSON.stringify([
      op,
      this.busy,
      snap.paused,
      snap.auto_confirm,
      [...running, ...waiting.slice(0, MAX_WAITING), ...finished.slice(0, MAX_FINISHED)].map((i) => [i.id, i.status, i.position, i.run_id, i.outcome, i.note]),
      waiting.length,
      finished.length,
    ]);
    if (key === this.key) return; // touch the DOM only when something shown changed
    this.key = key;

    this.panel.dataset.paused = String(Boolean(snap.paused));
    this.pauseButton.textContent = snap.paused ? "Resume queue" : "Pause queue";
    this.pauseButton.setAttribute("aria-pressed", String(Boolean(snap.paused)));
    $("queue-paused").hidden = !snap.paused;
    $("queue-count").textContent = `${running.length ? "1 running, " : ""}${waiting.length} waiting.`;
    $("queue-mode").textContent = snap.paused
      ? "Paused: nothing new starts (a running test goes on)."
      : snap.auto_confirm
        ? "Simulated rig: each item starts by itself when the rig is free."
        : "Each item waits for the operator's “specimens mounted” before it starts.";

    const rows = [...running.map((i) => this.item(i, null, 0)), ...waiting.slice(0, MAX_WAITING).map((i, k) => this.item(i, k, waiting.length))];
    if (waiting.length > MAX_WAITING) rows.push(el("li", { class: "muted q-more", text: `… and ${waiting.length - MAX_WAITING} more waiting` }));
    if (!rows.length) rows.push(el("li", { class: "muted q-empty", text: "nothing queued" }));
    this.list.replaceChildren(...rows);

    const shown = finished.slice(0, MAX_FINISHED);
    this.doneTitle.hidden = !shown.length;
    this.doneTitle.textContent = `finished, newest first${finished.length > MAX_FINISHED ? ` (last ${MAX_FINISHED} of ${finished.length})` : ""}`;
    this.doneList.replaceChildren(...shown.map((i) => this.item(i, null, 0)));
  }

  /** One item; `index` its place among the `count` waiting items (null: not waiting). */
  item(i, index, count) {
    const s = i.spec || {};
    const op = this.operator && !this.busy;
    const isCurrent = i.status === "running";
    const labels = [s.sample_label, s.specimen_label].filter(Boolean).join(" / ");
    const recipe = s.recipe ? `${s.recipe}${s.recipe_condition !== null && s.recipe_condition !== undefined ? ` #${s.recipe_condition + 1}` : ""}` : "";
    const button = (action, text, title, disabled, cls = "small") =>
      el("button", { type: "button", class: `${cls} queue-control q-${action}`, dataset: { action }, title, "aria-label": title, text, disabled: disabled || !op });
    const controls = [];
    if (WAITING.has(i.status)) {
      if (i.status === "awaiting_operator") controls.push(button("confirm", "Specimens mounted", "new specimens are mounted: let this test start", false, "small primary"));
      controls.push(
        button("up", "↑", "move up", index === 0),
        button("down", "↓", "move down", index === count - 1),
        button("remove", "✕", "remove from the queue", false),
      );
    } else if (i.status === "interrupted") {
      controls.push(button("remove", "✕", "remove from the queue", false));
    }
    const who = i.confirmed_by && i.status !== "queued" ? `confirmed by ${i.confirmed_by}` : "";
    return el(
      "li",
      {
        class: `queue-item q-item-${i.status}${isCurrent ? " current" : ""}`,
        dataset: { id: i.id, status: i.status, ...(i.run_id ? { runId: i.run_id } : {}), ...(i.outcome ? { outcome: i.outcome } : {}) },
        "aria-current": isCurrent ? "step" : undefined,
      },
      el(
        "div",
        { class: "q-line" },
        index !== null ? el("span", { class: "q-pos mono", text: `${index + 1}` }) : null,
        el("span", { class: `q-status q-status-${i.status}`, text: STATUS_TEXT[i.status] || i.status }),
        i.outcome ? el("span", { class: `q-outcome outcome outcome-${i.outcome}`, text: i.outcome }) : null,
        el("span", { class: "q-spec", text: specSummary(s) }),
      ),
      el(
        "div",
        { class: "q-line q-sub" },
        i.run_id ? el("a", { class: "q-run mono", href: `#run=${encodeURIComponent(i.run_id)}`, dataset: { runId: i.run_id }, title: "open this run in the history", text: i.run_id }) : null,
        labels ? el("span", { class: "q-labels", text: labels }) : null,
        recipe ? el("span", { class: "q-recipe muted", text: recipe }) : null,
        i.note ? el("span", { class: "q-note muted", text: i.note }) : null,
        !labels && !recipe && !i.run_id && !i.note ? el("span", { class: "muted", text: who || `queued by ${i.created_by || "?"}` }) : null,
        controls.length ? el("span", { class: "q-controls" }, ...controls) : null,
      ),
    );
  }
}
