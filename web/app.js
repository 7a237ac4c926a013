// ScoutMap operator dashboard: wiring of the modules in js/ (state, view, raster, render, legend, live,
// scouts, readout, paths, tasks) to the page's controls, the map canvas's pointer and keyboard input, and the
// fusion server's REST and WebSocket API. No build step: native ES modules, nothing fetched from the
// internet.

import * as api from "./js/api.js";
import { drawLegend, updateLegend } from "./js/legend.js";
import * as live from "./js/live.js";
import * as paths from "./js/paths.js";
import { busy, checkViewCoverage, recolour, scheduleRefresh } from "./js/raster.js";
import * as readout from "./js/readout.js";
import { draw } from "./js/render.js";
import * as scouts from "./js/scouts.js";
import * as tasks from "./js/tasks.js";
import { on, state } from "./js/state.js";
import { fitBox, panBy, toMission, toScreen, view, zoomAt } from "./js/view.js";

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");
const ZOOM_STEP = 1.25;
const PAN_STEP_PX = 80;
const DRAG_THRESHOLD_PX = 4;
// fitting leaves the axes (left, bottom), the toolbar (top) and the legend (bottom-left) clear
const FIT_PAD = { left: 64, right: 24, top: 56, bottom: 116 };
const DEFAULT_STATS = { slip: ["rate", "events", "footholds"], other: ["mean", "n", "std", "min", "max"] };

// ---- drawing -----------------------------------------------------------------------------------

let frame = null;
function requestRender() {
  if (frame !== null) return;
  frame = requestAnimationFrame(() => {
    frame = null;
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    draw(ctx);
    tasks.drawTasks(ctx);
    checkViewCoverage();
  });
}

function resize() {
  const rect = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(rect.width));
  const h = Math.max(1, Math.round(rect.height));
  // keep the centre where it was; the scale stays (the map does not jump when the panel reflows)
  view.width = w;
  view.height = h;
  canvas.width = Math.round(w * dpr);
  canvas.height = Math.round(h * dpr);
  if ((!view.fitted || view.auto) && state.meta && state.meta.bounds) fitBox(state.meta.bounds, FIT_PAD);
  requestRender();
}
new ResizeObserver(resize).observe(canvas);

function fit() {
  if (state.meta && state.meta.bounds) fitBox(state.meta.bounds, FIT_PAD);
  requestRender();
}

// ---- state events ------------------------------------------------------------------------------

let shownVersion = null;

on("raster", () => {
  if ((!view.fitted || view.auto) && state.meta && state.meta.bounds) fitBox(state.meta.bounds, FIT_PAD);
  updateLegend();
  const msg = $("map-msg");
  msg.hidden = !state.waiting;
  msg.textContent = state.waiting;
  requestRender();
});

on("meta", (meta) => {
  $("map-version").textContent = meta ? `v ${meta.version} · ${meta.tiles} tiles · res ${meta.res} m` : "v —";
  if (!meta) return;
  syncAgentSelect(meta.agents);
  syncStatSelect();
  scouts.syncFromMeta(meta);
  if (meta.version !== shownVersion) {
    const first = shownVersion === null;
    shownVersion = meta.version;
    if (!first) {
      readout.refreshHovered();
      paths.scheduleCompare(600);
    }
  }
});

on("scouts", requestRender);
on("paths", requestRender);
on("tasks", requestRender);
on("conn", (value) => {
  const el = $("conn-status");
  el.dataset.state = value;
  el.querySelector(".conn-text").textContent = { connected: "live", connecting: "connecting…", reconnecting: "reconnecting…" }[value];
});
on("error", (text) => {
  if (!state.raster) {
    const msg = $("map-msg");
    msg.hidden = false;
    msg.textContent = text;
  }
});

// ---- controls ----------------------------------------------------------------------------------

function statsOf(layer) {
  const info = state.meta && state.meta.layer_info && state.meta.layer_info[layer];
  return info ? info.stats : layer === "slip" ? DEFAULT_STATS.slip : DEFAULT_STATS.other;
}

function syncStatSelect() {
  const select = $("stat-select");
  const stats = statsOf(state.layer);
  if (!stats.includes(state.stat)) {
    const preferred = state.layer === "slip" ? "rate" : "mean";   // the server's defaults
    state.stat = stats.includes(preferred) ? preferred : stats[0];
  }
  const current = [...select.options].map((o) => o.value).join(",");
  if (current !== stats.join(",")) {
    select.replaceChildren(...stats.map((s) => new Option(s, s)));
  }
  select.value = state.stat;
}

function syncAgentSelect(agents) {
  const select = $("agent-select");
  const have = [...select.options].map((o) => o.value).filter(Boolean);
  if (have.join(",") === agents.join(",")) return;
  select.replaceChildren(new Option("Fused (all scouts)", ""), ...agents.map((a) => new Option(`only ${a}`, a)));
  if (state.agentView && !agents.includes(state.agentView)) state.agentView = "";
  select.value = state.agentView;
}

function saveUrl() {
  const params = new URLSearchParams(location.search);
  if (state.mission) params.set("mission", state.mission);
  params.set("layer", state.layer);
  params.set("stat", state.stat);
  history.replaceState(null, "", `${location.pathname}?${params}`);
}

$("layer-select").addEventListener("change", (e) => {
  state.layer = e.target.value;
  syncStatSelect();
  saveUrl();
  scheduleRefresh(true);
  updateLegend();
});
$("stat-select").addEventListener("change", (e) => {
  state.stat = e.target.value;
  saveUrl();
  scheduleRefresh(true);
  updateLegend();
});
$("agent-select").addEventListener("change", (e) => {
  state.agentView = e.target.value;
  scheduleRefresh(true);
});
let smoothTimer = null;
$("smooth-input").addEventListener("input", (e) => {
  const v = Number(e.target.value);
  const ok = e.target.value !== "" && Number.isFinite(v) && v >= 0 && v <= 50;
  e.target.setAttribute("aria-invalid", ok ? "false" : "true");
  if (!ok) return;
  clearTimeout(smoothTimer);
  smoothTimer = setTimeout(() => { state.smooth = v; scheduleRefresh(true); }, 250);
});
$("cmap-select").addEventListener("change", (e) => {
  state.cmap = e.target.value;
  recolour();
});
$("lock-range").addEventListener("change", (e) => {
  state.lockRange = e.target.checked;
  if (!state.lockRange) recolour();
});
$("zoom-in").addEventListener("click", () => { zoomAt(ZOOM_STEP); requestRender(); });
$("zoom-out").addEventListener("click", () => { zoomAt(1 / ZOOM_STEP); requestRender(); });
$("zoom-fit").addEventListener("click", fit);
$("export-png").addEventListener("click", exportPng);
for (const radio of document.querySelectorAll('input[name="mode"]')) {
  radio.addEventListener("change", () => { if (radio.checked) paths.setMode(radio.value); });
}
$("path-finish").addEventListener("click", () => paths.finishDraft());
$("path-undo").addEventListener("click", () => paths.undoPoint());
$("path-cancel").addEventListener("click", () => paths.cancelDraft());
$("width-input").addEventListener("change", () => { paths.readWidth(); paths.scheduleCompare(); });
$("mission-select").addEventListener("change", (e) => switchMission(e.target.value));

// ---- pointer and keyboard on the map -----------------------------------------------------------

let drag = null;

function localPoint(e) {
  const rect = canvas.getBoundingClientRect();
  return [e.clientX - rect.left, e.clientY - rect.top];
}

function setHover(px, py) {
  const [x, y] = toMission(px, py);
  const res = state.meta ? state.meta.res : null;
  $("cursor-pos").textContent = `x ${x.toFixed(2)} m · y ${y.toFixed(2)} m`;
  if (!res) { state.hover = { x, y, ix: null, iy: null }; return; }
  const ix = Math.floor(x / res);
  const iy = Math.floor(y / res);
  state.hover = { x, y, ix, iy };
  readout.hoverCell(ix, iy);
  requestRender();
}

canvas.addEventListener("pointerdown", (e) => {
  if (e.button !== 0) return;
  canvas.setPointerCapture(e.pointerId);
  const [px, py] = localPoint(e);
  drag = { x: px, y: py, moved: false };
});
canvas.addEventListener("pointermove", (e) => {
  const [px, py] = localPoint(e);
  if (drag) {
    const dx = px - drag.x;
    const dy = py - drag.y;
    if (!drag.moved && Math.hypot(dx, dy) >= DRAG_THRESHOLD_PX) {
      drag.moved = true;
      $("map-pane").classList.add("dragging");
    }
    if (drag.moved) {
      panBy(dx, dy);
      drag.x = px;
      drag.y = py;
      requestRender();
    }
  }
  setHover(px, py);
});
canvas.addEventListener("pointerup", (e) => {
  if (!drag) return;
  const wasDrag = drag.moved;
  drag = null;
  $("map-pane").classList.remove("dragging");
  if (!wasDrag) {
    const [x, y] = toMission(...localPoint(e));
    if (state.mode === "send") tasks.clickAt(x, y); else paths.clickAt(x, y);
  }
});
canvas.addEventListener("pointercancel", () => { drag = null; $("map-pane").classList.remove("dragging"); });
canvas.addEventListener("pointerleave", () => {
  if (drag) return;
  state.hover = null;
  $("cursor-pos").textContent = "";
  requestRender();
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const unit = e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1;
  const factor = Math.exp(-e.deltaY * unit * 0.0015);
  zoomAt(factor, ...localPoint(e));
  requestRender();
}, { passive: false });
canvas.addEventListener("dblclick", (e) => e.preventDefault());

window.addEventListener("keydown", (e) => {
  const t = e.target;
  if (t instanceof HTMLElement && (["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName) || t.isContentEditable)) return;
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const step = e.shiftKey ? PAN_STEP_PX * 3 : PAN_STEP_PX;
  let handled = true;
  switch (e.key) {
    case "+": case "=": zoomAt(ZOOM_STEP); break;
    case "-": case "_": zoomAt(1 / ZOOM_STEP); break;
    case "0": fit(); break;
    case "ArrowLeft": panBy(step, 0); break;
    case "ArrowRight": panBy(-step, 0); break;
    case "ArrowUp": panBy(0, step); break;
    case "ArrowDown": panBy(0, -step); break;
    case "Enter": if (state.mode === "draw" && state.draft.length >= 2) paths.finishDraft(); else handled = false; break;
    case "Escape": paths.cancelDraft(); break;
    case "Backspace": if (state.mode === "draw" && state.draft.length) paths.undoPoint(); else handled = false; break;
    default: handled = false;
  }
  if (handled) { e.preventDefault(); requestRender(); }
});

// ---- PNG export ----------------------------------------------------------------------------------

function exportPng() {
  const dpr = window.devicePixelRatio || 1;
  const out = document.createElement("canvas");
  out.width = canvas.width;
  out.height = canvas.height;
  const c = out.getContext("2d");
  c.setTransform(dpr, 0, 0, dpr, 0, 0);
  draw(c, { exportMode: true });
  tasks.drawTasks(c);
  drawLegend(c, 12, view.height - 20 - 84);
  const version = state.meta ? state.meta.version : 0;
  c.fillStyle = "rgba(13,17,23,0.85)";
  c.fillRect(52, 8, 520, 22);
  c.fillStyle = "#e6edf3";
  c.font = "600 13px sans-serif";
  c.textBaseline = "middle";
  c.textAlign = "left";
  c.fillText(`ScoutMap · ${state.mission} · map v${version} · ${new Date().toISOString().slice(0, 19)}Z`, 60, 19);
  const name = `scoutmap-${state.mission}-${state.layer}-${state.stat}-v${version}.png`;
  out.toBlob((blob) => {
    if (!blob) return;
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = name;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
    state.lastExport = { name, bytes: blob.size };
  }, "image/png");
}

// ---- missions and live -------------------------------------------------------------------------

const liveHandlers = {
  hello(ev, reconnected) {
    if (reconnected) { scouts.loadAgents().catch(console.error); scheduleRefresh(true); }
    else if (!state.meta || ev.version !== state.meta.version) scheduleRefresh(true);
  },
  tiles() { scheduleRefresh(false); },
  agent(ev) { scouts.onAgentEvent(ev); },
};

function switchMission(m) {
  if (!m || m === state.mission) return;
  state.mission = m;
  state.meta = null;
  state.raster = null;
  state.hover = null;
  shownVersion = null;
  view.fitted = false;
  view.auto = true;
  readout.clearReadout();
  $("readout").replaceChildren(Object.assign(document.createElement("p"), {
    className: "muted", textContent: "Hover the map to read every layer at a cell." }));
  scouts.resetScouts();
  paths.resetPaths();
  saveUrl();
  live.connect(m, liveHandlers);
  scheduleRefresh(true);
  scouts.loadAgents().catch(console.error);
  tasks.start();
}

async function loadMissions() {
  let list = [];
  try {
    list = (await api.listMissions()).missions.map((s) => s.mission);
  } catch (err) {
    console.error("missions", err);
  }
  const wanted = new URLSearchParams(location.search).get("mission");
  const names = [...new Set([...list, ...(wanted ? [wanted] : []), ...(state.mission ? [state.mission] : [])])].sort();
  const select = $("mission-select");
  const have = [...select.options].map((o) => o.value).join(",");
  if (have !== names.join(",")) select.replaceChildren(...names.map((n) => new Option(n, n)));
  const choice = state.mission || wanted || names[0];
  if (choice) {
    select.value = choice;
    switchMission(choice);
  } else {
    const msg = $("map-msg");
    msg.hidden = false;
    msg.textContent = "No mission yet: waiting for the first scout's tile delta…";
  }
  // keep the list current: new missions appear without a reload
  setTimeout(loadMissions, state.mission ? 10000 : 2000);
}

function initFromUrl() {
  const params = new URLSearchParams(location.search);
  const layer = params.get("layer");
  if (layer && [...$("layer-select").options].some((o) => o.value === layer)) state.layer = layer;
  $("layer-select").value = state.layer;
  const stat = params.get("stat");
  if (stat) state.stat = stat;
  syncStatSelect();
}

// ---- test and debugging hook (read-only by convention) -----------------------------------------

function pixelDigest() {
  const data = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  let h = 2166136261;
  for (let i = 0; i < data.length; i += 1) h = Math.imul(h ^ data[i], 16777619) >>> 0;
  return h.toString(16);
}

window.scoutmap = Object.freeze({
  state, view, toMission, toScreen,
  /** Page (client) coordinates of mission point (x, y). */
  pagePoint(x, y) {
    const rect = canvas.getBoundingClientRect();
    const [sx, sy] = toScreen(x, y);
    return [rect.left + sx, rect.top + sy];
  },
  /** True while a map refresh is waiting or running, or a frame is pending. */
  busy: () => busy() || frame !== null,
  pixelDigest,
});

initFromUrl();
updateLegend();
scouts.renderList();
paths.setMode("navigate");
paths.initWeights().catch(console.error);
paths.readWidth();
loadMissions();
