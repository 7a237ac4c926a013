// The colour legend: layer and statistic, the colour bar over the range drawn, tick values and the
// unit (from the mission meta), and the swatch of unknown cells. Also drawn into PNG exports.

import { COLORMAPS, LUT_SIZE } from "../colormaps.js";
import { LAYER_NAMES, STAT_NAMES, fmt, statUnit } from "./format.js";
import { effectiveRange } from "./raster.js";
import { state } from "./state.js";

const TICKS = 5;

function ticks() {
  const r = state.raster;
  if (!r || r.vmin === null) return [];
  const [lo, hi] = effectiveRange(r);
  const integer = ["n", "footholds", "events"].includes(r.stat);
  const out = [];
  for (let i = 0; i < TICKS; i++) {
    const v = lo + ((hi - lo) * i) / (TICKS - 1);
    out.push({ frac: i / (TICKS - 1), value: v, text: integer && Math.abs(hi - lo) >= 4 ? String(Math.round(v)) : fmt(v, 3) });
  }
  return out;
}

export function legendTitle() {
  const layer = LAYER_NAMES[state.layer] || state.layer;
  const stat = STAT_NAMES[state.stat] || state.stat;
  const who = state.agentView ? ` · ${state.agentView}` : "";
  const smooth = state.smooth > 0 ? ` · σ ${state.smooth}` : "";
  return `${layer} · ${stat}${who}${smooth}`;
}

export function updateLegend() {
  document.getElementById("legend-title").textContent = legendTitle();
  const unit = statUnit(state.layer, state.stat, state.meta);
  const unitEl = document.getElementById("legend-unit");
  unitEl.textContent = unit || "—";
  unitEl.dataset.unit = unit;
  const bar = document.getElementById("legend-bar");
  const ctx = bar.getContext("2d");
  const lut = COLORMAPS[state.cmap] || COLORMAPS.viridis;
  const img = ctx.createImageData(LUT_SIZE, 1);
  for (let i = 0; i < LUT_SIZE; i++) {
    img.data.set([lut[i * 3], lut[i * 3 + 1], lut[i * 3 + 2], 255], i * 4);
  }
  bar.width = LUT_SIZE;
  bar.height = 1;
  ctx.putImageData(img, 0, 0);
  const box = document.getElementById("legend-ticks");
  box.replaceChildren();
  const legend = document.getElementById("legend");
  const r = state.raster;
  legend.dataset.vmin = r && r.vmin !== null ? String(r.vmin) : "";
  legend.dataset.vmax = r && r.vmax !== null ? String(r.vmax) : "";
  for (const t of ticks()) {
    const span = document.createElement("span");
    span.style.left = `${(t.frac * 100).toFixed(2)}%`;
    span.textContent = t.text;
    box.append(span);
  }
  if (!box.childElementCount) {
    const span = document.createElement("span");
    span.textContent = "no known cell";
    box.append(span);
  }
}

/** The legend drawn onto a canvas context at (x, y), for PNG exports. */
export function drawLegend(ctx, x, y) {
  const w = 300;
  const h = 72;
  ctx.save();
  ctx.fillStyle = "rgba(13,17,23,0.9)";
  ctx.strokeStyle = "#2b3541";
  ctx.fillRect(x, y, w, h);
  ctx.strokeRect(x + 0.5, y + 0.5, w - 1, h - 1);
  ctx.fillStyle = "#e6edf3";
  ctx.font = "600 13px sans-serif";
  ctx.textBaseline = "top";
  ctx.fillText(legendTitle(), x + 10, y + 8);
  const lut = COLORMAPS[state.cmap] || COLORMAPS.viridis;
  const barW = w - 20;
  for (let i = 0; i < barW; i++) {
    const j = Math.round((i / (barW - 1)) * (LUT_SIZE - 1)) * 3;
    ctx.fillStyle = `rgb(${lut[j]},${lut[j + 1]},${lut[j + 2]})`;
    ctx.fillRect(x + 10 + i, y + 28, 1, 12);
  }
  ctx.fillStyle = "#e6edf3";
  ctx.font = "11px sans-serif";
  for (const t of ticks()) {
    ctx.textAlign = t.frac === 0 ? "left" : t.frac === 1 ? "right" : "center";
    ctx.fillText(t.text, x + 10 + t.frac * barW, y + 43);
  }
  ctx.textAlign = "left";
  ctx.fillStyle = "#8d98a5";
  ctx.fillText(`unit: ${statUnit(state.layer, state.stat, state.meta)}`, x + 10, y + 57);
  ctx.restore();
}
