// The live channel: WS /api/v1/missions/{m}/live. Tile events schedule a (throttled) re-fetch, agent
// events move the scouts; a dropped connection is retried with backoff (0.5 s doubling to 5 s) and,
// once back, everything on screen is re-fetched because events may have been missed meanwhile. With
// --auth the token goes as a subprotocol (auth.js); a refused handshake is retried like a drop, and
// the REST calls' 401 is what asks the operator for a token.

import * as api from "./api.js";
import { wsProtocols } from "./auth.js";
import { emit, state } from "./state.js";

const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 5000;

let socket = null;
let retryTimer = null;
let backoff = BACKOFF_MIN_MS;
let handlers = null;
let generation = 0;

function setConn(value) {
  state.conn = value;
  emit("conn", value);
}

/**
 * Connect to mission `m`'s live events. `on` = {tiles(ev), agent(ev), hello(ev, reconnected)}.
 * Connecting again (another mission) closes the previous socket first.
 */
export function connect(m, on) {
  handlers = on;
  disconnect();
  const mine = ++generation;
  open(m, mine, false);
}

export function disconnect() {
  generation += 1;
  if (retryTimer !== null) { clearTimeout(retryTimer); retryTimer = null; }
  if (socket) {
    const s = socket;
    socket = null;
    s.onclose = null;
    s.close();
  }
}

function open(m, mine, reconnecting) {
  setConn(reconnecting ? "reconnecting" : "connecting");
  let ws;
  try {
    ws = new WebSocket(api.liveUrl(m), wsProtocols()); // the token, if any, as a subprotocol
  } catch (err) {
    scheduleRetry(m, mine);
    return;
  }
  socket = ws;
  ws.onopen = () => { backoff = BACKOFF_MIN_MS; setConn("connected"); };
  ws.onmessage = (msg) => {
    if (mine !== generation) return;
    let ev;
    try { ev = JSON.parse(msg.data); } catch (_) { return; }
    state.counters.wsMessages += 1;
    if (ev.type === "hello") handlers.hello(ev, reconnecting);
    else if (ev.type === "tiles") { state.counters.tileEvents += 1; handlers.tiles(ev); }
    else if (ev.type === "agent") handlers.agent(ev);
  };
  ws.onclose = () => {
    if (mine !== generation) return;
    socket = null;
    scheduleRetry(m, mine);
  };
  ws.onerror = () => { /* onclose follows and retries */ };
}

function scheduleRetry(m, mine) {
  setConn("reconnecting");
  retryTimer = setTimeout(() => {
    retryTimer = null;
    if (mine === generation) open(m, mine, true);
  }, backoff);
  backoff = Math.min(BACKOFF_MAX_MS, backoff * 2);
}
