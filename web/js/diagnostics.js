// The Diagnostics panel's rows: each count from the heartbeat's health with what it means.
//
// Overruns (server/devices/sim/simulated_rig.py): the simulated rig makes its samples paced to
// the wall clock × the speed asked; when it falls more than 0.05 s behind, it counts an
// overrun and restarts its clock from there, so simulated time runs slower than asked rather
// than jumping. No sample is skipped: every sample is still computed at the 10 kHz control
// rate, so the data are exact; only the pace was not kept. On the serial rig the same field
// counts sample pages the server dropped because it could not take them in time (their
// samples are missing; cycles with missing samples are skipped, never fitted).

import { num } from "./format.js";

const plural = (n, one, many) => `${n} ${n === 1 ? one : many}`;

/** Serial link counters a person can act on, in words (others are left out). */
const COUNTERS = {
  crc_errors: ["link frames with a bad checksum", "frames discarded because their checksum was wrong (noise or a bad cable)"],
  framing_errors: ["malformed link frames", "frames that could not be decoded"],
  bytes_discarded: ["bytes discarded", "bytes between frames that were not part of any frame"],
  samples_lost: ["samples lost on the link", "samples the DSP sent that never arrived (a gap in the recording)"],
};

/** [{key, label, value, count, means}] for the rig `kind` ("sim"/"serial"), its `health`
 * (the heartbeat's, with `dropped_pages`) and the websocket `link` status. */
export function diagnosticsRows(kind, health, link) {
  const h = health || {};
  const rows = [];
  const overruns = Number(h.overruns || 0);
  if (kind === "serial") {
    rows.push({
      key: "overruns",
      label: "Sample pages dropped by the server",
      value: plural(overruns, "page", "pages"),
      count: overruns,
      means: "pages from the rig the server could not take in time; their samples are missing from the recording and the cycles they fall in are skipped. 0 means nothing was lost.",
    });
  } else {
    rows.push({
      key: "overruns",
      label: "Real-time pace (overruns)",
      value: plural(overruns, "overrun", "overruns"),
      count: overruns,
      means:
        "times the simulated rig fell more than 0.05 s behind the wall clock (× the speed asked) and slowed its clock to catch up. " +
        "The data are still exact: no sample is skipped and every one is computed at the 10 kHz control rate; only the simulation ran slower than asked, " +
        "usually because the computer was busy (more likely at a speed above 1). 0 means it kept pace.",
    });
  }
  const dropped = Number(h.dropped_pages || 0);
  rows.push({
    key: "dropped_pages",
    label: "Live pages not sent to slow screens",
    value: plural(dropped, "page", "pages"),
    count: dropped,
    means: "live waveform pages skipped for screens that could not keep up. Only the live display missed them: the recorded data, cycles, states and trips are complete.",
  });
  if (h.lag_s !== undefined) {
    rows.push({
      key: "lag_s",
      label: "Rig lag",
      value: `${num(Number(h.lag_s || 0), 3)} s`,
      count: 0,
      means: "how far the newest samples are behind the rig's clock right now.",
    });
  }
  const age = h.last_sample_age_s;
  rows.push({
    key: "link",
    label: "Rig link",
    value: h.connected === false || h.link_ok === false ? "not connected" : h.connected ? "connected" : "—",
    count: h.connected === false || h.link_ok === false ? 1 : 0,
    means: typeof age === "number" ? `last sample ${num(age, 3)} s ago.` : "no sample yet.",
  });
  if (h.worker_alive === false) {
    rows.push({ key: "worker", label: "Control worker", value: "stopped", count: 1, means: "the part of the server that runs the rig has stopped: restart the server." });
  }
  for (const [name, [label, means]] of Object.entries(COUNTERS)) {
    const n = h.counters ? h.counters[name] : undefined;
    if (typeof n === "number") rows.push({ key: name, label, value: String(n), count: n, means: `${means}.` });
  }
  const l = link || {};
  const beat = typeof l.heartbeatAgeMs === "number" ? `${(l.heartbeatAgeMs / 1000).toFixed(0)} s ago` : "—";
  rows.push({
    key: "heartbeat",
    label: "Server heartbeat",
    value: l.phase === "open" ? beat : "not connected",
    count: l.phase === "open" && !l.stale ? 0 : 1,
    means: "the server says it is alive once a second; more than 3 s without it makes the page stale.",
  });
  return rows;
}
