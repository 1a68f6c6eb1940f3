// The live link: one websocket to /ws that reconnects by itself.
//
// * Exponential backoff with jitter, capped (0.5 s, 1 s, 2 s, ... at most 10 s); the attempt
//   counter resets once the server's hello arrives.
// * "stale": the socket is open but no heartbeat for more than STALE_MS (the server sends one
//   a second). After DEAD_MS without any message the socket is closed and reopened, so a
//   frozen connection (half-open TCP) does not hang the page.
// * Status changes go to onStatus({phase, attempt, retryInMs, closeCode, closeReason,
//   heartbeatAgeMs, stale, reconnected}); messages go to onMessage(msg).

export const STALE_MS = 3000;
const DEAD_MS = 10000;
const BACKOFF_BASE_MS = 500;
const BACKOFF_CAP_MS = 10000;

export function backoffMs(attempt) {
  const raw = Math.min(BACKOFF_CAP_MS, BACKOFF_BASE_MS * 2 ** Math.max(0, attempt - 1));
  return Math.round(raw * (0.8 + 0.4 * Math.random()));
}

export class LiveLink {
  constructor({ url, onMessage, onStatus }) {
    this.url = url || `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
    this.onMessage = onMessage;
    this.onStatus = onStatus;
    this.ws = null;
    this.attempt = 0;
    this.everConnected = false;
    this.lastHeartbeat = 0;
    this.lastMessage = 0;
    this.retryTimer = null;
    this.retryAt = 0;
    this.closeCode = null;
    this.closeReason = "";
    this.wanted = false;
    this.phase = "idle";
    this.watchdog = null;
  }

  start() {
    this.wanted = true;
    if (!this.watchdog) this.watchdog = setInterval(() => this.check(), 500);
    this.open();
  }

  stop() {
    this.wanted = false;
    clearTimeout(this.retryTimer);
    clearInterval(this.watchdog);
    this.watchdog = null;
    if (this.ws) {
      const ws = this.ws;
      this.ws = null;
      ws.close(1000, "page closed the link");
    }
    this.setPhase("idle");
  }

  /** Reconnect now (e.g. after logging in, so the new cookie is used). */
  restart() {
    this.stop();
    this.attempt = 0;
    this.start();
  }

  open() {
    clearTimeout(this.retryTimer);
    this.retryTimer = null;
    this.attempt += 1;
    this.setPhase("connecting");
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (err) {
      this.closeReason = String(err);
      this.scheduleRetry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      if (this.ws !== ws) return;
      this.lastMessage = this.lastHeartbeat = performance.now();
      this.setPhase("open");
    };
    ws.onmessage = (ev) => {
      if (this.ws !== ws) return;
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return;
      }
      const now = performance.now();
      this.lastMessage = now;
      if (msg.type === "heartbeat" || msg.type === "hello") this.lastHeartbeat = now;
      if (msg.type === "hello") {
        const reconnected = this.everConnected;
        this.everConnected = true;
        this.attempt = 0;
        this.closeCode = null;
        this.closeReason = "";
        this.emit({ reconnected });
      }
      this.onMessage(msg);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.closeCode = ev.code;
      this.closeReason = ev.reason || "";
      this.scheduleRetry();
    };
    ws.onerror = () => {
      /* onclose follows */
    };
  }

  scheduleRetry() {
    if (!this.wanted) return;
    const wait = backoffMs(this.attempt);
    this.retryAt = performance.now() + wait;
    this.setPhase("closed");
    this.retryTimer = setTimeout(() => this.open(), wait);
  }

  check() {
    if (this.phase === "open") {
      const now = performance.now();
      if (now - this.lastMessage > DEAD_MS && this.ws) {
        const ws = this.ws;
        this.ws = null;
        ws.close(4000, "no message for 10 s");
        this.closeCode = 4000;
        this.closeReason = "no message for 10 s";
        this.scheduleRetry();
        return;
      }
    }
    this.emit();
  }

  setPhase(phase) {
    this.phase = phase;
    this.emit();
  }

  status() {
    const now = performance.now();
    const age = this.phase === "open" ? now - this.lastHeartbeat : null;
    return {
      phase: this.phase,
      attempt: this.attempt,
      retryInMs: this.phase === "closed" ? Math.max(0, this.retryAt - now) : null,
      closeCode: this.closeCode,
      closeReason: this.closeReason,
      heartbeatAgeMs: age,
      stale: age !== null && age > STALE_MS,
      everConnected: this.everConnected,
      // the attempt in progress, or the next one while waiting to retry
      tryNumber: this.phase === "closed" ? this.attempt + 1 : this.attempt,
    };
  }

  emit(extra = {}) {
    if (this.onStatus) this.onStatus({ ...this.status(), ...extra });
  }
}
