// Scouts: current poses and trails (GET agents for the trails so far, then live agent events), a
// stable colour per scout and a visibility toggle each.

import * as api from "./api.js";
import { swatchToggle } from "./dom.js";
import { fmt } from "./format.js";
import { emit, state } from "./state.js";

// Bright, mutually distinct hues that stay readable over viridis/cividis (none is a viridis colour).
const PALETTE = ["#ff8c42", "#ff5c8a", "#4dd0e1", "#f4f1de", "#c792ea", "#ff4d4d", "#ffe66d", "#8ecae6"];
const TRAIL_MIN_STEP_M = 0.05;   // live points closer than this to the last one are not kept
const TRAIL_MAX = 5000;

/** A colour that does not depend on discovery order: scout-N gets palette[N-1], others a name hash. */
export function colourOf(name) {
  const m = /(\d+)$/.exec(name);
  let i;
  if (m) i = (Number(m[1]) + PALETTE.length - 1) % PALETTE.length;
  else {
    let h = 0;
    for (const ch of name) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
    i = h % PALETTE.length;
  }
  return PALETTE[i];
}

function scout(name) {
  let s = state.scouts.get(name);
  if (!s) {
    s = { name, color: colourOf(name), visible: true, pose: null, t: null, online: null, trail: [] };
    state.scouts.set(name, s);
  }
  return s;
}

/** Load every agent's pose and trail (at start and after a reconnect: events may have been missed). */
export async function loadAgents() {
  const m = state.mission;
  if (!m) return;
  let body;
  try {
    body = await api.agents(m);
  } catch (err) {
    if (err.status === 404) return;   // no mission yet
    throw err;
  }
  if (state.mission !== m) return;
  for (const a of body.agents) {
    const s = scout(a.agent);
    s.pose = a.pose;
    s.t = a.t;
    s.online = a.online;
    s.robot = a.robot;
    s.trail = a.trail.map(([, x, y]) => [x, y]);
    if (a.pose) appendTrail(s, a.pose.p[0], a.pose.p[1]);
  }
  renderList();
  emit("scouts");
}

/** Update online flags and new agents from the mission meta (no trails: cheap at every refresh). */
export function syncFromMeta(meta) {
  if (!meta) return;
  let added = false;
  for (const name of meta.agents) {
    if (!state.scouts.has(name)) { scout(name); added = true; }
  }
  if (added) renderList();
}

function appendTrail(s, x, y) {
  const last = s.trail[s.trail.length - 1];
  if (last && Math.hypot(x - last[0], y - last[1]) < TRAIL_MIN_STEP_M) return;
  s.trail.push([x, y]);
  if (s.trail.length > TRAIL_MAX) s.trail.splice(0, s.trail.length - TRAIL_MAX);
}

/** A live `agent` event: move the marker, grow the trail. */
export function onAgentEvent(ev) {
  const s = scout(ev.agent);
  const isNew = s.pose === null && s.trail.length === 0;
  s.pose = ev.pose;
  s.t = ev.t;
  s.online = true;
  appendTrail(s, ev.pose.p[0], ev.pose.p[1]);
  state.counters.agentEvents += 1;
  if (isNew) renderList(); else updateRow(s);
  emit("scouts");
}

export function resetScouts() {
  state.scouts.clear();
  renderList();
}

function rowMeta(s) {
  const status = s.online === null ? "" : s.online ? "online" : "offline";
  const t = s.t === null || s.t === undefined ? "" : ` · t ${fmt(s.t, 4)} s`;
  const pts = ` · ${s.trail.length} pts`;
  return { status, text: `${status}${t}${pts}` };
}

function updateRow(s) {
  const el = document.querySelector(`[data-testid="scout-meta-${CSS.escape(s.name)}"]`);
  if (!el) return;
  const { status, text } = rowMeta(s);
  el.textContent = text;
  el.className = `meta ${status}`;
}

export function renderList() {
  const list = document.getElementById("scout-list");
  list.replaceChildren();
  const names = [...state.scouts.keys()].sort();
  if (!names.length) {
    const li = document.createElement("li");
    li.className = "muted";
    li.textContent = "No scout has reported yet.";
    list.append(li);
    return;
  }
  for (const name of names) {
    const s = state.scouts.get(name);
    const li = document.createElement("li");
    const id = `scout-toggle-${name}`;
    const [box, label] = swatchToggle({
      id, testid: id, checked: s.visible, color: s.color, text: name,
      onToggle: (checked) => { s.visible = checked; emit("scouts"); },
    });
    const meta = document.createElement("span");
    meta.dataset.testid = `scout-meta-${name}`;
    const { status, text } = rowMeta(s);
    meta.className = `meta ${status}`;
    meta.textContent = text;
    li.append(box, label, meta);
    list.append(li);
  }
}
