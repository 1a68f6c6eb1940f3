// REST calls to the server (same origin; the session cookie goes along).
// Every call resolves to {ok, status, data, message}; it never throws on an HTTP error, so
// callers show the server's message instead of a stack trace.

async function request(method, path, body) {
  const init = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, init);
  } catch (err) {
    return { ok: false, status: 0, data: null, message: `server unreachable (${err.message})` };
  }
  let data = null;
  const type = resp.headers.get("content-type") || "";
  if (type.includes("application/json")) {
    try {
      data = await resp.json();
    } catch {
      data = null;
    }
  }
  return { ok: resp.ok, status: resp.status, data, message: resp.ok ? "" : errorText(resp, data) };
}

/** A readable message from a FastAPI error body (string detail or a 422 list). */
export function errorText(resp, data) {
  const detail = data && data.detail;
  if (typeof detail === "string") return `${resp.status}: ${detail}`;
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).filter((p) => p !== "body").join(".")}: ${d.msg}`).join("; ");
  }
  return `${resp.status} ${resp.statusText || ""}`.trim();
}

export const getJSON = (path) => request("GET", path);
export const postJSON = (path, body) => request("POST", path, body === undefined ? {} : body);

export const api = {
  whoami: () => getJSON("/api/whoami"),
  login: (token) => postJSON("/api/login", { token }),
  logout: () => postJSON("/api/logout"),
  rig: () => getJSON("/api/rig"),
  schema: () => getJSON("/api/spec/schema"),
  presets: () => getJSON("/api/presets"),
  recipes: () => getJSON("/api/recipes"),
  start: (spec) => postJSON("/api/rig/start", spec),
  stop: () => postJSON("/api/rig/stop"),
  abort: () => postJSON("/api/rig/abort"),
  acknowledge: () => postJSON("/api/rig/acknowledge"),
  runs: (query) => getJSON(`/api/runs?${new URLSearchParams(query)}`),
  run: (id) => getJSON(`/api/runs/${encodeURIComponent(id)}`),
  runCycles: (id, maxPoints = 4000) => getJSON(`/api/runs/${encodeURIComponent(id)}/cycles?max_points=${maxPoints}`),
};

export const runLinks = {
  cyclesCsv: (id) => `/api/runs/${encodeURIComponent(id)}/cycles.csv`,
  samplesCsv: (id, decimate) =>
    `/api/runs/${encodeURIComponent(id)}/samples.csv?decimate=${encodeURIComponent(decimate)}`,
};
