// Hover readout: every layer's statistics at the cell under the cursor and the contributing agents,
// from GET cell (debounced, one request per cell; the newest hover always wins).

import * as api from "./api.js";
import { LAYER_NAMES, fmt } from "./format.js";
import { colourOf } from "./scouts.js";
import { state } from "./state.js";

const DEBOUNCE_MS = 120;
const STATS = ["n", "mean", "std", "min", "max"];
let timer = null;
let asked = null;     // "ix,iy" of the newest request
let seq = 0;

/** The cursor is over cell (ix, iy): fetch it after a short pause (cursor sweeps cost nothing). */
export function hoverCell(ix, iy) {
  const key = `${ix},${iy}`;
  if (key === asked) return;
  asked = key;
  if (timer !== null) clearTimeout(timer);
  timer = setTimeout(() => { timer = null; fetchCell(ix, iy); }, DEBOUNCE_MS);
}

/** The map changed (live update): read the hovered cell again. */
export function refreshHovered() {
  if (state.hover) {
    asked = null;
    hoverCell(state.hover.ix, state.hover.iy);
  }
}

export function clearReadout() {
  asked = null;
  state.cell = null;
}

async function fetchCell(ix, iy) {
  const m = state.mission;
  const res = state.meta ? state.meta.res : null;
  if (!m || !res) return;
  const mine = ++seq;
  try {
    // the cell centre: the answer's x, y then name the cell, whatever sub-cell point the cursor was on
    const cell = await api.cell(m, (ix + 0.5) * res, (iy + 0.5) * res);
    if (mine !== seq || state.mission !== m) return;
    state.cell = cell;
    state.counters.cells += 1;
    render(cell);
  } catch (err) {
    if (mine !== seq) return;
    const box = document.getElementById("readout");
    box.replaceChildren(Object.assign(document.createElement("p"), { className: "muted", textContent: `cell: ${err.message}` }));
  }
}

function td(value, testid, digits = 4) {
  const el = document.createElement("td");
  el.textContent = fmt(value, digits);
  el.dataset.testid = testid;
  el.dataset.value = value === null || value === undefined ? "null" : String(value);
  if (value === null || value === undefined) el.className = "na";
  return el;
}

function render(cell) {
  const box = document.getElementById("readout");
  box.dataset.ix = String(cell.ix);
  box.dataset.iy = String(cell.iy);
  box.dataset.version = String(cell.version);
  const head = document.createElement("div");
  head.className = "readout-head";
  const where = document.createElement("span");
  where.dataset.testid = "readout-cell";
  where.textContent = `cell (${cell.ix}, ${cell.iy}) · tile (${cell.tile[0]}, ${cell.tile[1]})`;
  const centre = document.createElement("span");
  centre.className = "muted";
  const [x0, y0, x1, y1] = cell.cell_bounds;
  centre.textContent = `x ${fmt((x0 + x1) / 2, 6)} m, y ${fmt((y0 + y1) / 2, 6)} m`;
  const badge = document.createElement("span");
  badge.className = `badge ${cell.known ? "known" : "unknown"}`;
  badge.textContent = cell.known ? "known" : "unknown";
  head.append(where, badge, centre);

  const table = document.createElement("table");
  table.className = "cells";
  const thead = table.createTHead().insertRow();
  for (const h of ["layer", ...STATS]) {
    const th = document.createElement("th");
    th.textContent = h;
    thead.append(th);
  }
  const body = table.createTBody();
  for (const [name, v] of Object.entries(cell.layers)) {
    const row = body.insertRow();
    const th = document.createElement("th");
    const unit = document.createElement("span");
    unit.className = "unit";
    unit.textContent = cell.units[name];
    th.append(LAYER_NAMES[name] || name, unit);
    th.scope = "row";
    row.append(th);
    for (const s of STATS) row.append(td(v[s], `cell-${name}-${s}`));
  }
  const slip = document.createElement("table");
  slip.className = "cells";
  const sh = slip.createTHead().insertRow();
  for (const h of ["slip", "footholds", "events", "rate"]) {
    const th = document.createElement("th");
    th.textContent = h;
    sh.append(th);
  }
  const sr = slip.createTBody().insertRow();
  const sth = document.createElement("th");
  sth.scope = "row";
  sth.textContent = "counts";
  sr.append(sth, td(cell.slip.footholds, "cell-slip-footholds"), td(cell.slip.events, "cell-slip-events"),
    td(cell.slip.rate, "cell-slip-rate"));

  const agents = document.createElement("div");
  agents.className = "agents-line";
  agents.dataset.testid = "cell-agents";
  agents.dataset.agents = cell.agents.join(",");
  if (cell.agents.length) {
    agents.append("contributed by ");
    for (const a of cell.agents) {
      const chip = document.createElement("span");
      chip.className = "chip";
      chip.style.background = colourOf(a);
      chip.textContent = a;
      agents.append(chip);
    }
  } else {
    agents.textContent = "no contributing scout";
  }
  box.replaceChildren(head, table, slip, agents);
}
