// Paths: draw polylines by clicking waypoints, evaluate them (paths/evaluate), keep several named
// paths and compare them side by side (paths/compare: the paper's Table I metrics), and ask the
// planner for a route between two clicked points (paths/plan). Weights and width apply to all three.

import * as api from "./api.js";
import { swatchToggle } from "./dom.js";
import { fmt, pct } from "./format.js";
import { emit, state } from "./state.js";

const COLOURS = ["#ffffff", "#7ee787", "#79c0ff", "#ff7b72", "#d2a8ff", "#ffa657", "#56d4dd", "#f778ba"];
const PLAN_COLOUR = "#ffd33d";
const WEIGHT_NAMES = ["length", "cot", "slip", "giim", "giam", "unknown"];
const WEIGHT_LABELS = {
  length: "length (per m)", cot: "CoT", slip: "slip rate", giim: "GIIM (rad, −)", giam: "GIAM (m/s², −)",
  unknown: "unknown cell (per m)",
};
// the server's defaults (fusion_server.paths.Weights), used only when /openapi.json cannot be read
const FALLBACK_WEIGHTS = { length: 1.0, cot: 0.5, slip: 5.0, giim: 0.5, giam: 0.05, unknown: 3.0 };
const METRICS = [
  // key, label, format, better ("lo" | "hi" | null)
  ["length", "length (m)", (v) => fmt(v, 4), null],
  ["slip_events", "slip events", (v) => fmt(v), "lo"],
  ["slip_rate", "slip rate", (v) => fmt(v, 3), "lo"],
  ["cot_mean", "mean CoT", (v) => fmt(v, 4), "lo"],
  ["giim_mean", "mean GIIM (rad)", (v) => fmt(v, 4), "hi"],
  ["giim_min", "min GIIM (rad)", (v) => fmt(v, 4), "hi"],
  ["giam_mean", "mean GIAM (m/s²)", (v) => fmt(v, 4), "hi"],
  ["giam_min", "min GIAM (m/s²)", (v) => fmt(v, 4), "hi"],
  ["coverage", "coverage", pct, "hi"],
  ["cost", "cost", (v) => fmt(v, 5), "lo"],
];

let defaults = { ...FALLBACK_WEIGHTS };
let compareTimer = null;
let compareSeq = 0;
let planCount = 0;
let pathCount = 0;

function status(text, error = false) {
  const el = document.getElementById("path-status");
  el.textContent = text;
  el.classList.toggle("error", error);
}

// ---- weights ---------------------------------------------------------------------------------

/** Weight inputs with the server's documented defaults (read from its OpenAPI schema). */
export async function initWeights() {
  try {
    const spec = await api.openapi();
    const props = spec.components.schemas.CostWeights.properties;
    for (const name of WEIGHT_NAMES) {
      if (props[name] && typeof props[name].default === "number") defaults[name] = props[name].default;
    }
  } catch (_) { /* keep the fallback */ }
  const grid = document.getElementById("weights-grid");
  grid.replaceChildren();
  for (const name of WEIGHT_NAMES) {
    const label = document.createElement("label");
    label.htmlFor = `weight-${name}`;
    label.textContent = WEIGHT_LABELS[name];
    const input = document.createElement("input");
    Object.assign(input, { type: "number", id: `weight-${name}`, min: "0", step: "0.05", value: String(defaults[name]) });
    input.dataset.testid = `weight-${name}`;
    input.addEventListener("change", () => { readWeights(); scheduleCompare(); });
    grid.append(label, input);
  }
  document.getElementById("weights-reset").addEventListener("click", () => {
    for (const name of WEIGHT_NAMES) document.getElementById(`weight-${name}`).value = String(defaults[name]);
    readWeights();
    scheduleCompare();
  });
  readWeights();
}

function readWeights() {
  const out = {};
  for (const name of WEIGHT_NAMES) {
    const input = document.getElementById(`weight-${name}`);
    const v = Number(input.value);
    const ok = input.value !== "" && Number.isFinite(v) && v >= 0;
    input.setAttribute("aria-invalid", ok ? "false" : "true");
    out[name] = ok ? v : defaults[name];
  }
  state.weights = out;
  return out;
}

export function readWidth() {
  const input = document.getElementById("width-input");
  const v = Number(input.value);
  const ok = Number.isFinite(v) && v > 0 && v <= 50;
  input.setAttribute("aria-invalid", ok ? "false" : "true");
  if (ok) state.width = v;
  return state.width;
}

// ---- modes and clicks ------------------------------------------------------------------------

const HINTS = {
  draw: "Draw path: click to add waypoints · Enter or “Finish path” evaluates · Backspace undoes · Esc cancels",
  plan: "Plan route: click the start, then the goal",
};

export function setMode(mode) {
  state.mode = mode;
  document.getElementById(`mode-${mode}`).checked = true;
  document.getElementById("map-pane").dataset.mode = mode;
  const hint = document.getElementById("mode-hint");
  hint.hidden = !HINTS[mode];
  hint.textContent = HINTS[mode] || "";
  if (mode !== "draw") state.draft = [];
  if (mode !== "plan") state.planPick = [];
  updateDraftButtons();
  emit("paths");
}

/** A click on the map at mission point (x, y) in the current mode. */
export function clickAt(x, y) {
  if (state.mode === "draw") {
    state.draft.push([x, y]);
    updateDraftButtons();
    emit("paths");
  } else if (state.mode === "plan") {
    if (state.planPick.length >= 2) state.planPick = [];
    state.planPick.push([x, y]);
    emit("paths");
    if (state.planPick.length === 2) plan(state.planPick[0], state.planPick[1]);
    else status("Start set: click the goal.");
  }
}

function updateDraftButtons() {
  const n = state.draft.length;
  document.getElementById("path-finish").disabled = n < 2;
  document.getElementById("path-undo").disabled = n < 1;
  document.getElementById("path-cancel").disabled = n < 1 && state.planPick.length < 1;
}

export function undoPoint() {
  state.draft.pop();
  updateDraftButtons();
  emit("paths");
}

export function cancelDraft() {
  state.draft = [];
  state.planPick = [];
  updateDraftButtons();
  status("");
  emit("paths");
}

function uniqueName(wanted) {
  const taken = new Set(state.paths.map((p) => p.name));
  if (!taken.has(wanted)) return wanted;
  for (let i = 2; ; i++) if (!taken.has(`${wanted} (${i})`)) return `${wanted} (${i})`;
}

function nextColour() {
  const used = new Set(state.paths.map((p) => p.color));
  return COLOURS.find((c) => !used.has(c)) || COLOURS[state.paths.length % COLOURS.length];
}

/** Turn the drawn waypoints into a named path and evaluate it. */
export async function finishDraft() {
  if (state.draft.length < 2 || !state.mission) return;
  const input = document.getElementById("path-name");
  pathCount += 1;
  const name = uniqueName(input.value.trim() || `Path ${pathCount}`);
  input.value = "";
  input.placeholder = `Path ${pathCount + 1}`;
  const path = { name, points: state.draft.slice(), color: nextColour(), visible: true, planned: false,
    evaluation: null, rank: null, width: readWidth() };
  state.draft = [];
  updateDraftButtons();
  state.paths.push(path);
  renderPaths();
  emit("paths");
  status(`Evaluating ${name}…`);
  try {
    path.evaluation = await api.evaluatePath(state.mission, { points: path.points, width: path.width, weights: readWeights() });
    status(`${name}: ${fmt(path.evaluation.length, 4)} m, cost ${fmt(path.evaluation.cost, 5)}`);
  } catch (err) {
    status(`${name}: ${err.message}`, true);
  }
  renderPaths();
  scheduleCompare(0);
}

async function plan(start, goal) {
  const m = state.mission;
  if (!m) return;
  status("Planning…");
  try {
    const body = await api.planPath(m, { start, goal, weights: readWeights(), width: readWidth() });
    planCount += 1;
    const path = { name: uniqueName(`Plan ${planCount}`), points: body.points, color: PLAN_COLOUR, visible: true,
      planned: true, evaluation: body.evaluation, rank: null, width: state.width, gridCells: body.grid_cells };
    state.paths.push(path);
    state.planPick = [];
    status(`${path.name}: ${body.points.length} points, ${fmt(body.evaluation.length, 4)} m, cost ${fmt(body.evaluation.cost, 5)}`);
    renderPaths();
    emit("paths");
    scheduleCompare(0);
  } catch (err) {
    state.planPick = [];
    status(`plan: ${err.message}`, true);
    emit("paths");
  }
}

// ---- compare ---------------------------------------------------------------------------------

/** Re-evaluate every kept path together (width, weights or the map changed). */
export function scheduleCompare(delayMs = 300) {
  if (!state.paths.length) { renderTable(); return; }
  if (compareTimer !== null) clearTimeout(compareTimer);
  compareTimer = setTimeout(() => { compareTimer = null; compare(); }, delayMs);
}

async function compare() {
  const m = state.mission;
  if (!m || !state.paths.length) return;
  const mine = ++compareSeq;
  const width = readWidth();
  const paths = Object.fromEntries(state.paths.map((p) => [p.name, p.points]));
  try {
    const body = await api.comparePaths(m, { paths, width, weights: readWeights() });
    if (mine !== compareSeq) return;
    for (const ev of body.paths) {
      const p = state.paths.find((q) => q.name === ev.name);
      if (p) { p.evaluation = ev; p.rank = ev.rank; p.width = width; }
    }
    state.counters.compares += 1;
    if (body.paths.length > 1) status(`${body.paths.length} paths compared · cheapest: ${body.paths[0].name}`);
  } catch (err) {
    if (mine === compareSeq) status(`compare: ${err.message}`, true);
  }
  renderPaths();
  emit("paths");
}

export function resetPaths() {
  state.paths = [];
  state.draft = [];
  state.planPick = [];
  renderPaths();
  updateDraftButtons();
}

// ---- panel -----------------------------------------------------------------------------------

export function renderPaths() {
  const list = document.getElementById("path-list");
  list.replaceChildren();
  state.paths.forEach((p, i) => {
    const li = document.createElement("li");
    const [box, label] = swatchToggle({
      id: `path-visible-${i}`, testid: `path-visible-${p.name}`, checked: p.visible, color: p.color,
      text: p.planned ? `${p.name} (planned)` : p.name,
      onToggle: (checked) => { p.visible = checked; emit("paths"); },
    });
    const meta = document.createElement("span");
    meta.className = "meta";
    meta.textContent = p.rank ? `#${p.rank}` : "";
    const remove = document.createElement("button");
    remove.type = "button";
    remove.textContent = "Remove";
    remove.setAttribute("aria-label", `Remove ${p.name}`);
    remove.dataset.testid = `path-remove-${p.name}`;
    remove.addEventListener("click", () => {
      state.paths = state.paths.filter((q) => q !== p);
      renderPaths();
      emit("paths");
      scheduleCompare(0);
    });
    li.append(box, label, meta, remove);
    list.append(li);
  });
  renderTable();
}

function renderTable() {
  const table = document.getElementById("compare-table");
  const shown = state.paths.filter((p) => p.evaluation);
  table.hidden = !shown.length;
  table.replaceChildren();
  if (!shown.length) return;
  shown.sort((a, b) => (a.rank || 1e9) - (b.rank || 1e9));
  const caption = table.createCaption();
  caption.className = "muted";
  caption.style.textAlign = "left";
  caption.textContent = `width ${fmt(state.width)} m · ranked by cost`;
  const head = table.createTHead().insertRow();
  const corner = document.createElement("th");
  corner.textContent = "metric";
  head.append(corner);
  for (const p of shown) {
    const th = document.createElement("th");
    th.scope = "col";
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = p.color;
    th.append(sw, document.createTextNode(p.rank ? `${p.name} #${p.rank}` : p.name));
    head.append(th);
  }
  const body = table.createTBody();
  for (const [key, label, format, better] of METRICS) {
    const row = body.insertRow();
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = label;
    row.append(th);
    const values = shown.map((p) => p.evaluation[key]);
    const known = values.filter((v) => v !== null && v !== undefined);
    const best = !better || known.length < 2 ? null : better === "lo" ? Math.min(...known) : Math.max(...known);
    shown.forEach((p, i) => {
      const v = values[i];
      const td = document.createElement("td");
      td.textContent = format(v);
      td.dataset.testid = `metric-${p.name}-${key}`;
      td.dataset.value = v === null || v === undefined ? "null" : String(v);
      if (best !== null && v === best) td.className = "best";
      row.append(td);
    });
  }
}
