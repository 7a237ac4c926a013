// Team exploration on the dashboard: every scout's target and planned path, the frontier blocks and the
// field (drawn over the map), the coverage (a number and a small plot over time), each scout's
// contribution, the tasks list, and "send this scout here" (map click mode "send", a PUT of the task).
// Polls GET tasks and coverage every few seconds; a scout that fell or went offline is shown as such.

import * as api from "./api.js";
import { colourOf } from "./scouts.js";
import { emit, state } from "./state.js";
import { toScreen, view } from "./view.js";

const POLL_MS = 2000;
const HISTORY_MAX = 600;

state.tasks = null;          // GET tasks: {field, block_m, covered, frontier, tasks: [...]}
state.coverage = null;       // GET coverage?block_m=<the planner's block>
state.coverageHistory = [];  // [[seconds since the page opened, covered share], ...]
state.counters.taskPolls = 0;

const $ = (id) => document.getElementById(id);
const started = performance.now();
let timer = null;
let polledMission = null;

/** Start (or restart, on a mission switch) polling the mission's tasks and coverage. */
export function start() {
  clearTimeout(timer);
  if (polledMission !== state.mission) {
    polledMission = state.mission;
    state.tasks = null;
    state.coverage = null;
    state.coverageHistory = [];
    render();
  }
  poll();
}

async function poll() {
  clearTimeout(timer);
  const m = state.mission;
  if (m) {
    try {
      const body = await api.tasks(m);
      const cov = await api.coverage(m, body.block_m);
      if (state.mission === m) {
        state.tasks = body;
        state.coverage = cov;
        state.coverageHistory.push([(performance.now() - started) / 1000, cov.covered]);
        if (state.coverageHistory.length > HISTORY_MAX) state.coverageHistory.shift();
        state.counters.taskPolls += 1;
        render();
        emit("tasks");
      }
    } catch (err) {
      if (err.status !== 404) console.error("tasks", err);   // 404: the mission does not exist yet
    }
  }
  timer = setTimeout(poll, POLL_MS);
}

function setStatus(text, isError = false) {
  const el = $("task-status");
  el.textContent = text;
  el.classList.toggle("error", isError);
}

/** A map click in mode "send": send the chosen scout to (x, y). */
export async function clickAt(x, y) {
  const agent = $("send-agent").value;
  if (!agent || !state.mission) { setStatus("No scout to send yet.", true); return; }
  try {
    const view_ = await api.putTask(state.mission, agent, [x, y]);
    setStatus(`${agent} sent to (${x.toFixed(2)}, ${y.toFixed(2)}) m: ${view_.reason}`);
  } catch (err) {
    setStatus(err.message, true);
  }
  await poll();
}

async function clearOverride(agent) {
  try {
    await api.putTask(state.mission, agent, null);
    setStatus(`${agent} back to the planner`);
  } catch (err) {
    setStatus(err.message, true);
  }
  await poll();
}

function stateOf(t) {
  if (t.fallen) return "fallen";
  if (!t.online) return "offline";
  return t.task_state || "online";
}

// ---- side panel ------------------------------------------------------------------------------------

function render() {
  const body = state.tasks;
  const cov = state.coverage;
  $("coverage-value").textContent = cov ? `${(cov.covered * 100).toFixed(1)} % of ${cov.blocks} blocks` : "—";
  drawPlot();
  const contrib = $("contrib-list");
  contrib.replaceChildren(...Object.entries(cov ? cov.agents : {}).map(([agent, share]) => {
    const li = document.createElement("li");
    li.dataset.testid = `contrib-${agent}`;
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colourOf(agent);
    li.append(sw, document.createTextNode(`${agent} ${(share * 100).toFixed(1)} %`));
    return li;
  }));
  const list = $("task-list");
  const rows = body ? body.tasks : [];
  list.replaceChildren(...rows.map((t) => {
    const li = document.createElement("li");
    li.dataset.testid = `task-row-${t.agent}`;
    const s = stateOf(t);
    li.dataset.state = s;
    li.className = `task ${s}`;
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colourOf(t.agent);
    const what = t.target ? `${t.reason} → (${t.target[0].toFixed(1)}, ${t.target[1].toFixed(1)})`
      : t.reason.replace("_", " ");
    const text = document.createElement("span");
    text.textContent = `${t.agent} · ${s} · ${what}`;
    li.append(sw, text);
    if (t.override) {
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = "clear";
      b.dataset.testid = `task-clear-${t.agent}`;
      b.addEventListener("click", () => clearOverride(t.agent));
      li.append(b);
    }
    return li;
  }));
  if (!rows.length) {
    const li = document.createElement("li");
    li.className = "muted";
    li.textContent = "No scout has a task yet.";
    list.append(li);
  }
  const select = $("send-agent");
  const names = rows.map((t) => t.agent);
  const have = [...select.options].map((o) => o.value);
  if (have.join(",") !== names.join(",")) {
    const keep = select.value;
    select.replaceChildren(...names.map((n) => new Option(n, n)));
    if (names.includes(keep)) select.value = keep;
  }
}

function drawPlot() {
  const c = $("coverage-plot");
  const g = c.getContext("2d");
  const W = c.width;
  const H = c.height;
  g.fillStyle = "#0d1117";
  g.fillRect(0, 0, W, H);
  g.strokeStyle = "rgba(230,237,243,0.15)";
  g.strokeRect(0.5, 0.5, W - 1, H - 1);
  const h = state.coverageHistory;
  if (!h.length) return;
  const t0 = h[0][0];
  const span = Math.max(1, h[h.length - 1][0] - t0);
  g.beginPath();
  h.forEach(([t, v], i) => {
    const x = 2 + ((t - t0) / span) * (W - 4);
    const y = H - 2 - v * (H - 4);
    if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
  });
  g.strokeStyle = "#4dd0e1";
  g.lineWidth = 2;
  g.stroke();
}

// ---- map overlay -----------------------------------------------------------------------------------

/** Draw the field, the frontier blocks, each scout's planned path and target, and fallen/offline marks. */
export function drawTasks(ctx) {
  const body = state.tasks;
  if (!body) return;
  const [xmin, ymin, xmax, ymax] = body.field;
  const [fx0, fy0] = toScreen(xmin, ymax);
  const [fx1, fy1] = toScreen(xmax, ymin);
  ctx.save();
  ctx.setLineDash([6, 6]);
  ctx.strokeStyle = "rgba(230,237,243,0.55)";
  ctx.lineWidth = 1.5;
  ctx.strokeRect(fx0, fy0, fx1 - fx0, fy1 - fy0);
  ctx.setLineDash([]);
  const half = body.block_m / 2;
  const size = body.block_m * view.scale;
  ctx.fillStyle = "rgba(255,230,109,0.25)";
  ctx.strokeStyle = "rgba(255,230,109,0.55)";
  ctx.lineWidth = 1;
  for (const [x, y] of body.frontier) {
    const [sx, sy] = toScreen(x - half, y + half);
    ctx.fillRect(sx, sy, size, size);
    ctx.strokeRect(sx + 0.5, sy + 0.5, size - 1, size - 1);
  }
  for (const t of body.tasks) {
    const colour = colourOf(t.agent);
    if (t.path.length >= 2) {
      ctx.beginPath();
      t.path.forEach(([x, y], i) => {
        const [sx, sy] = toScreen(x, y);
        if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
      });
      ctx.strokeStyle = "rgba(0,0,0,0.7)";
      ctx.lineWidth = 4;
      ctx.stroke();
      ctx.strokeStyle = colour;
      ctx.lineWidth = 2;
      ctx.setLineDash([4, 4]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    if (t.target) {
      const [sx, sy] = toScreen(t.target[0], t.target[1]);
      ctx.beginPath();
      ctx.arc(sx, sy, 8, 0, 2 * Math.PI);
      ctx.lineWidth = 3;
      ctx.strokeStyle = "#0d1117";
      ctx.stroke();
      ctx.lineWidth = 2;
      ctx.strokeStyle = colour;
      ctx.stroke();
      ctx.beginPath();
      ctx.moveTo(sx - 12, sy); ctx.lineTo(sx + 12, sy);
      ctx.moveTo(sx, sy - 12); ctx.lineTo(sx, sy + 12);
      ctx.stroke();
    }
    const s = stateOf(t);
    if ((s === "fallen" || s === "offline") && t.position) {
      const [sx, sy] = toScreen(t.position[0], t.position[1]);
      ctx.strokeStyle = s === "fallen" ? "#ff4d4d" : "#8b949e";
      ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.moveTo(sx - 9, sy - 9); ctx.lineTo(sx + 9, sy + 9);
      ctx.moveTo(sx + 9, sy - 9); ctx.lineTo(sx - 9, sy + 9);
      ctx.stroke();
      ctx.fillStyle = ctx.strokeStyle;
      ctx.font = "600 11px sans-serif";
      ctx.textAlign = "left";
      ctx.textBaseline = "top";
      ctx.fillText(s, sx + 12, sy + 4);
    }
  }
  ctx.restore();
}
