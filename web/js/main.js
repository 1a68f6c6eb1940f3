// Wires the panels together: role -> controls, websocket messages -> status, plots and the
// queue, buttons and the Escape key -> REST commands.

import { api, fieldErrors } from "./api.js";
import { Auth } from "./auth.js";
import { CalibrationBanner } from "./calwarn.js";
import { SpecForm } from "./form.js";
import { HistoryPanel } from "./history.js";
import { LivePlots } from "./plots.js";
import { QueuePanel, specSummary } from "./queue.js";
import { RecipePicker } from "./recipes.js";
import { StatusPanel } from "./status.js";
import { LiveLink } from "./ws.js";

const $ = (id) => document.getElementById(id);
const TERMINAL = new Set(["completed", "stopped", "aborted", "tripped", "failed"]);

const status = new StatusPanel();
const calibration = new CalibrationBanner($("notice"));
const form = new SpecForm($("spec-fields"));
const picker = new RecipePicker($("recipe-picker"), $("recipe-info"), form);
const history = new HistoryPanel();
const queue = new QueuePanel({ onOpenRun: openRun });
const LABELS = ["operator", "sample_label", "specimen_label", "notes"];
picker.onChoice = (choice) => {
  const n = choice && choice.recipe ? (choice.recipe.conditions || []).length : 0;
  $("queue-recipe-row").hidden = n < 2;
  if (n >= 2) $("queue-recipe-button").textContent = `Queue whole recipe: all ${n} conditions of ${choice.recipe.name}`;
};
const plots = new LivePlots({ scope: $("plot-scope"), trends: $("plot-trends"), bath: $("plot-bath"), rate: $("plot-rate"), trendTitle: $("trend-title") });
plots.onFrame = () => status.renderProgress();
status.slowSource = () => plots.latestSlow;

let loaded = false;
let busy = false;
let queueing = false; // an add to the queue is on its way
let appliedRole;

const link = new LiveLink({
  onMessage(msg) {
    switch (msg.type) {
      case "hello":
        status.onHello(msg);
        awaitRecord(msg.state, msg.run);
        calibration.recall(msg.rig && msg.rig.rig_id, msg.run);
        plots.setRun(msg.run);
        queue.refresh(); // catch up on changes made while this page was not connected
        if (msg.role && msg.role !== auth.role) auth.refresh();
        break;
      case "state":
        status.setState(msg.state, msg.run);
        calibration.onRun(msg.run);
        plots.setRun(msg.run);
        if (TERMINAL.has(msg.state.state) && history.available !== false) history.refresh();
        awaitRecord(msg.state, msg.run);
        break;
      case "page":
        plots.onPage(msg);
        break;
      case "cycles": // the cycles since the last message, oldest first
        for (const metrics of msg.metrics) plots.onCycle({ run_id: msg.run_id, metrics });
        if (msg.metrics.length) status.onCycle({ run_id: msg.run_id, metrics: msg.metrics.at(-1) });
        break;
      case "trip":
        status.setTrip({ reason: msg.reason, values: msg.values, run_id: msg.run_id });
        break;
      case "heartbeat":
        status.onHeartbeat(msg);
        break;
      case "queue": // any change of the queue, from any screen or the runner
        queue.onMessage(msg.queue);
        break;
      case "calibration_warning": // a standard run started with calibration problems
        calibration.show(msg);
        break;
      default:
        return;
    }
    if (msg.type !== "page" && msg.type !== "cycles") updateControls();
  },
  onStatus(s) {
    status.setLink(s);
    updateControls();
  },
});

const auth = new Auth(onRole);
auth.onName = (name) => form.setOperator(name); // the run's operator is the logged-in user

function isOperator() {
  return auth.role === "operator";
}

let controlsKey = "";

/** Enable what the role and the rig state allow; a viewer gets every control disabled. */
function updateControls() {
  const op = isOperator();
  const open = status.link.phase === "open";
  const state = status.stateName;
  const active = status.active;
  const key = `${op}|${open}|${state}|${busy}|${queueing}`;
  if (key === controlsKey) return; // called on every status change: touch the DOM only on a change
  controlsKey = key;
  for (const node of document.querySelectorAll(".op-control")) node.disabled = !op;
  // the form stays editable during a run: the next tests are prepared and queued meanwhile
  form.setDisabled(!op);
  $("recipe-picker").disabled = !op;
  $("queue-add-button").disabled = !op || queueing;
  $("queue-recipe-button").disabled = !op || queueing;
  $("start-button").disabled = !op || busy || !open || active || state === "tripped";
  // Stop and abort stay available whenever the state is unknown (link down): both are idempotent.
  $("stop-button").disabled = !op || !(active || !open);
  $("abort-button").disabled = !op || !(active || !open);
  $("ack-button").disabled = !op || state !== "tripped";
  document.body.dataset.state = state;
}

function say(text, kind = "info") {
  const node = $("action-message");
  node.textContent = text;
  node.dataset.kind = kind;
}

async function command(name, call) {
  if (!isOperator()) {
    say("only the operator can do that", "error");
    return null;
  }
  const res = await call();
  if (res.ok) say(`${name}: ok`, "ok");
  else say(`${name} refused: ${res.message}`, "error");
  return res;
}

async function start() {
  if (!isOperator()) {
    say("only the operator can do that", "error");
    return;
  }
  if ($("start-button").disabled) return;
  const spec = form.collect();
  if (!spec) {
    say("not sent: fix the highlighted fields", "error");
    return;
  }
  busy = true;
  updateControls();
  try {
    const res = await command("start", () => api.start(spec));
    if (res && res.status === 422) form.showServerErrors(res.data && res.data.detail, res.message);
  } finally {
    busy = false;
    updateControls();
  }
}

/** Queue `body` (one request or a list); 422 messages go on the form's fields. */
async function enqueue(body, what) {
  queueing = true;
  updateControls();
  try {
    const res = await queue.add(body);
    if (!res) return;
    if (res.ok) {
      const added = (res.data && res.data.added) || [];
      const waiting = (res.data.items || []).filter((i) => ["queued", "awaiting_operator", "confirmed"].includes(i.status)).length;
      say(`queued ${added.length === 1 ? specSummary(added[0].spec) : `${added.length} tests`} (${what}); ${waiting} waiting${res.data.paused ? ", queue paused" : ""}`, "ok");
    } else {
      say(`add to queue refused: ${res.message}`, "error");
      if (res.status === 422) {
        const errors = fieldErrors(res.data && res.data.detail, "spec").map((e) => ({ loc: e.path ? e.path.split(".") : [], msg: e.msg }));
        form.showServerErrors(errors, res.message);
      }
    }
  } finally {
    queueing = false;
    updateControls();
  }
}

/** "Add to queue": the form's spec, checked like Start; nothing is sent when a field is wrong. */
function addToQueue() {
  if (!isOperator()) {
    say("only the operator can do that", "error");
    return;
  }
  if (queueing) return;
  const spec = form.collect();
  if (!spec) {
    say("not queued: fix the highlighted fields", "error");
    return;
  }
  enqueue({ spec }, "from the form");
}

/** Every condition of the picked recipe (condition "all"), with the form's labels. */
function queueRecipe() {
  if (!isOperator()) {
    say("only the operator can do that", "error");
    return;
  }
  const choice = picker.current;
  if (queueing || !choice || !choice.recipe) return;
  const labels = form.collectPaths(LABELS);
  if (!labels) {
    say("not queued: fix the highlighted fields", "error");
    return;
  }
  const body = { recipe: choice.recipe.name, condition: "all" };
  for (const [k, v] of Object.entries(labels)) if (v !== null && v !== "") body[k] = v;
  enqueue(body, `whole recipe ${choice.recipe.name}`);
}

/** A run in the history tab's per-run view (from a queue item's run link, or #run=ID). */
function openRun(id) {
  if (!id) return;
  showTab("history");
  history.show(id).then(() => {
    if (location.hash !== `#run=${encodeURIComponent(id)}`) window.history.replaceState(null, "", `#run=${encodeURIComponent(id)}`);
  });
  $("run-view").scrollIntoView({ block: "start" });
}

const stop = () => (isOperator() ? command("stop", api.stop) : null);
const abort = () => (isOperator() ? command("abort", api.abort) : null);
const acknowledge = () => (isOperator() ? command("acknowledge", api.acknowledge) : null);

$("start-button").addEventListener("click", start);
$("stop-button").addEventListener("click", stop);
$("abort-button").addEventListener("click", abort);
$("ack-button").addEventListener("click", acknowledge);
$("queue-add-button").addEventListener("click", addToQueue);
$("run-view-close").addEventListener("click", () => {
  if (location.hash.startsWith("#run=")) window.history.replaceState(null, "", location.pathname + location.search);
});
$("queue-recipe-button").addEventListener("click", queueRecipe);
/** After a run ends, the way to its view (scar entry, report) once its record is final. */
async function awaitRecord(state, run) {
  const id = TERMINAL.has(state.state) && run ? run.run_id : null;
  $("run-next").hidden = true;
  for (let i = 0; id && i < 120; i += 1) {
    const res = await api.run(id);
    if (res.ok && !res.data.live && (!res.data.spec.recipe || res.data.conformance)) break;
    await new Promise((done) => setTimeout(done, 500));
  }
  if (id && status.run && status.run.run_id === id) $("run-next").hidden = false;
}
$("run-next-link").addEventListener("click", (ev) => {
  ev.preventDefault();
  if (status.run) openRun(status.run.run_id);
});
$("spec-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  start();
});
document.addEventListener("keydown", (ev) => {
  if (ev.key === "Escape" && isOperator() && (status.active || status.link.phase !== "open")) {
    ev.preventDefault();
    stop();
  }
});
$("trend-window").addEventListener("change", (ev) => plots.setWindow(ev.target.value));

for (const tab of document.querySelectorAll("[data-tab]")) {
  tab.addEventListener("click", () => showTab(tab.dataset.tab));
}

function showTab(name) {
  for (const tab of document.querySelectorAll("[data-tab]")) tab.setAttribute("aria-selected", String(tab.dataset.tab === name));
  $("tab-live").hidden = name !== "live";
  $("tab-history").hidden = name !== "history";
  if (name === "history" && auth.role !== "none") history.refresh();
  if (name === "live") window.dispatchEvent(new Event("resize")); // plotly refits its figures
  plots.setVisible(name === "live");
}

async function loadData() {
  const schema = await api.schema();
  if (!schema.ok) {
    $("spec-fields").textContent = `test specification unavailable: ${schema.message}`;
    return false;
  }
  form.build(schema.data);
  await picker.load();
  history.refresh();
  const m = /^#run=(.+)$/.exec(location.hash);
  if (m) openRun(decodeURIComponent(m[1]));
  return true;
}

async function onRole(role) {
  if (role === appliedRole) return;
  appliedRole = role;
  queue.setOperator(role === "operator");
  history.setOperator(role === "operator");
  if (role === "none" && auth.enabled) {
    link.stop();
    queue.stop();
    status.notice("Log in with the viewer or operator token (or open the URL the server printed).", "warn");
    updateControls();
    return;
  }
  status.hideNotice();
  if (!loaded) loaded = await loadData();
  link.restart();
  queue.start();
  updateControls();
}

async function boot() {
  if (!window.Plotly) status.notice("plotly.js did not load (/static/plotly.min.js): no plots.", "warn");
  const role = await auth.refresh();
  await onRole(role);
  window.__dashboard = { status, plots, link, auth, history, form, queue };
}

boot();
