// Wires the panels together: role -> controls, websocket messages -> status and plots,
// buttons and the Escape key -> REST commands.

import { api } from "./api.js";
import { Auth } from "./auth.js";
import { SpecForm } from "./form.js";
import { HistoryPanel } from "./history.js";
import { LivePlots } from "./plots.js";
import { RecipePicker } from "./recipes.js";
import { StatusPanel } from "./status.js";
import { LiveLink } from "./ws.js";

const $ = (id) => document.getElementById(id);
const TERMINAL = new Set(["completed", "stopped", "aborted", "tripped", "failed"]);

const status = new StatusPanel();
const form = new SpecForm($("spec-fields"));
const picker = new RecipePicker($("recipe-picker"), $("recipe-info"), form);
const history = new HistoryPanel();
const plots = new LivePlots({ scope: $("plot-scope"), trends: $("plot-trends"), rate: $("plot-rate"), trendTitle: $("trend-title") });
plots.onFrame = () => status.renderProgress();

let loaded = false;
let busy = false;
let appliedRole;

const link = new LiveLink({
  onMessage(msg) {
    switch (msg.type) {
      case "hello":
        status.onHello(msg);
        plots.setRun(msg.run);
        if (msg.role && msg.role !== auth.role) auth.refresh();
        break;
      case "state":
        status.setState(msg.state, msg.run);
        plots.setRun(msg.run);
        if (TERMINAL.has(msg.state.state) && history.available !== false) history.refresh();
        break;
      case "page":
        plots.onPage(msg);
        break;
      case "cycle":
        status.onCycle(msg);
        plots.onCycle(msg);
        break;
      case "trip":
        status.setTrip({ reason: msg.reason, values: msg.values, run_id: msg.run_id });
        break;
      case "heartbeat":
        status.onHeartbeat(msg);
        break;
      default:
        return;
    }
    if (msg.type !== "page" && msg.type !== "cycle") updateControls();
  },
  onStatus(s) {
    status.setLink(s);
    updateControls();
  },
});

const auth = new Auth(onRole);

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
  const key = `${op}|${open}|${state}|${busy}`;
  if (key === controlsKey) return; // called on every status change: touch the DOM only on a change
  controlsKey = key;
  for (const node of document.querySelectorAll(".op-control")) node.disabled = !op;
  form.setDisabled(!op || active);
  $("recipe-picker").disabled = !op || active;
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

const stop = () => (isOperator() ? command("stop", api.stop) : null);
const abort = () => (isOperator() ? command("abort", api.abort) : null);
const acknowledge = () => (isOperator() ? command("acknowledge", api.acknowledge) : null);

$("start-button").addEventListener("click", start);
$("stop-button").addEventListener("click", stop);
$("abort-button").addEventListener("click", abort);
$("ack-button").addEventListener("click", acknowledge);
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
  return true;
}

async function onRole(role) {
  if (role === appliedRole) return;
  appliedRole = role;
  if (role === "none" && auth.enabled) {
    link.stop();
    status.notice("Log in with the viewer or operator token (or open the URL the server printed).", "warn");
    updateControls();
    return;
  }
  status.hideNotice();
  if (!loaded) loaded = await loadData();
  link.restart();
  updateControls();
}

async function boot() {
  if (!window.Plotly) status.notice("plotly.js did not load (/static/plotly.min.js): no plots.", "warn");
  const role = await auth.refresh();
  await onRole(role);
  window.__dashboard = { status, plots, link, auth, history, form };
}

boot();
