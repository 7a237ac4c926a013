// Draws the map canvas: unknown-ground hatching over the raster's extent, the raster (1 px per cell,
// scaled with smoothing off), a mission-frame grid with axes and a scale bar, paths with their
// corridors, the path being drawn, scout trails and pose markers, and the hovered cell.

import { fmtMetres, niceStep } from "./format.js";
import { state } from "./state.js";
import { toScreen, view } from "./view.js";

let hatch = null;

function hatchPattern(ctx) {
  if (hatch) return hatch;
  const tile = document.createElement("canvas");
  tile.width = 8;
  tile.height = 8;
  const t = tile.getContext("2d");
  t.fillStyle = "#1b1f25";
  t.fillRect(0, 0, 8, 8);
  t.strokeStyle = "#2f353e";
  t.lineWidth = 2;
  t.beginPath();
  t.moveTo(-2, 10); t.lineTo(10, -2);
  t.moveTo(6, 10); t.lineTo(10, 6);
  t.moveTo(-2, 2); t.lineTo(2, -2);
  t.stroke();
  hatch = ctx.createPattern(tile, "repeat");
  return hatch;
}

/** Redraw the whole canvas (CSS-pixel coordinates; the context carries the device-pixel ratio). */
export function draw(ctx, { exportMode = false } = {}) {
  const W = view.width;
  const H = view.height;
  ctx.save();
  ctx.fillStyle = "#090c10";
  ctx.fillRect(0, 0, W, H);
  drawRaster(ctx);
  drawGrid(ctx, W, H);
  drawPaths(ctx);
  drawScouts(ctx);
  drawDraft(ctx);
  if (!exportMode) drawHover(ctx);
  drawAxes(ctx, W, H);
  drawScaleBar(ctx, W, H);
  ctx.restore();
  state.counters.renders += 1;
}

function drawRaster(ctx) {
  const r = state.raster;
  if (!r || !r.shape[0] || !r.shape[1]) return;
  const [ny, nx] = r.shape;
  const [x0, y1] = toScreen(r.origin[0], r.origin[1] + ny * r.res);
  const w = nx * r.res * view.scale;
  const h = ny * r.res * view.scale;
  ctx.fillStyle = hatchPattern(ctx);
  ctx.fillRect(x0, y1, w, h);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(r.image, x0, y1, w, h);
  ctx.strokeStyle = "rgba(141,152,165,0.35)";
  ctx.lineWidth = 1;
  ctx.strokeRect(Math.round(x0) + 0.5, Math.round(y1) + 0.5, Math.round(w), Math.round(h));
}

function gridStep() {
  return niceStep(90 / view.scale);
}

function drawGrid(ctx, W, H) {
  const step = gridStep();
  const [xa] = [view.cx - W / 2 / view.scale];
  const xb = view.cx + W / 2 / view.scale;
  const ya = view.cy - H / 2 / view.scale;
  const yb = view.cy + H / 2 / view.scale;
  ctx.lineWidth = 1;
  ctx.strokeStyle = "rgba(230,237,243,0.08)";
  ctx.beginPath();
  for (let x = Math.ceil(xa / step) * step; x <= xb; x += step) {
    const sx = Math.round(toScreen(x, 0)[0]) + 0.5;
    ctx.moveTo(sx, 0); ctx.lineTo(sx, H);
  }
  for (let y = Math.ceil(ya / step) * step; y <= yb; y += step) {
    const sy = Math.round(toScreen(0, y)[1]) + 0.5;
    ctx.moveTo(0, sy); ctx.lineTo(W, sy);
  }
  ctx.stroke();
  // mission origin
  const [ox, oy] = toScreen(0, 0);
  if (ox > -20 && ox < W + 20 && oy > -20 && oy < H + 20) {
    ctx.strokeStyle = "rgba(230,237,243,0.55)";
    ctx.beginPath();
    ctx.moveTo(ox - 8, oy); ctx.lineTo(ox + 8, oy);
    ctx.moveTo(ox, oy - 8); ctx.lineTo(ox, oy + 8);
    ctx.stroke();
  }
}

function drawAxes(ctx, W, H) {
  const step = gridStep();
  const band = 20;
  ctx.fillStyle = "rgba(13,17,23,0.82)";
  ctx.fillRect(0, H - band, W, band);
  ctx.fillRect(0, 0, 46, H - band);
  ctx.fillStyle = "#aab4bf";
  ctx.font = "11px sans-serif";
  ctx.textBaseline = "middle";
  ctx.textAlign = "center";
  const xa = view.cx - W / 2 / view.scale;
  const xb = view.cx + W / 2 / view.scale;
  for (let x = Math.ceil(xa / step) * step; x <= xb; x += step) {
    const sx = toScreen(x, 0)[0];
    if (sx < 60 || sx > W - 76) continue;
    ctx.fillText(fmtMetres(x, step), sx, H - band / 2);
  }
  ctx.textAlign = "right";
  const ya = view.cy - H / 2 / view.scale;
  const yb = view.cy + H / 2 / view.scale;
  for (let y = Math.ceil(ya / step) * step; y <= yb; y += step) {
    const sy = toScreen(0, y)[1];
    if (sy < 28 || sy > H - band - 8) continue;
    ctx.fillText(fmtMetres(y, step), 42, sy);
  }
  ctx.fillStyle = "#e6edf3";
  ctx.font = "600 11px sans-serif";
  ctx.textAlign = "right";
  ctx.fillText("x (m) →", W - 8, H - band / 2);
  ctx.textAlign = "left";
  ctx.fillText("↑ y (m)", 4, 12);
}

function drawScaleBar(ctx, W, H) {
  const metres = niceStep(120 / view.scale);
  const px = metres * view.scale;
  const x1 = W - 24;
  const x0 = x1 - px;
  const y = H - 64;
  ctx.strokeStyle = "#e6edf3";
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(x0, y - 5); ctx.lineTo(x0, y); ctx.lineTo(x1, y); ctx.lineTo(x1, y - 5);
  ctx.stroke();
  ctx.fillStyle = "#e6edf3";
  ctx.font = "600 12px sans-serif";
  ctx.textAlign = "center";
  ctx.textBaseline = "bottom";
  const label = metres >= 1 ? `${fmtMetres(metres, metres)} m` : `${Math.round(metres * 100)} cm`;
  ctx.fillText(label, (x0 + x1) / 2, y - 6);
}

function polyline(ctx, points) {
  ctx.beginPath();
  points.forEach(([x, y], i) => {
    const [sx, sy] = toScreen(x, y);
    if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
  });
}

/** Stroke the current path twice: a dark casing under a coloured line, readable on any colour map. */
function outlinedStroke(ctx, color, width, casing, casingWidth, { dash = [], alpha = 1 } = {}) {
  ctx.strokeStyle = casing;
  ctx.lineWidth = casingWidth;
  ctx.stroke();
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  ctx.globalAlpha = alpha;
  ctx.setLineDash(dash);
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.globalAlpha = 1;
}

function drawPaths(ctx) {
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  for (const p of state.paths) {
    if (!p.visible || p.points.length < 2) continue;
    // the evaluated corridor, at its true width
    polyline(ctx, p.points);
    ctx.strokeStyle = p.color;
    ctx.globalAlpha = 0.18;
    ctx.lineWidth = Math.max(2, p.width * view.scale);
    ctx.stroke();
    ctx.globalAlpha = 1;
    polyline(ctx, p.points);
    outlinedStroke(ctx, p.color, 2.5, "rgba(0,0,0,0.7)", 5, { dash: p.planned ? [8, 5] : [] });
    const [ex, ey] = toScreen(...p.points[p.points.length - 1]);
    const [bx, by] = toScreen(...p.points[0]);
    marker(ctx, bx, by, p.color, "");
    marker(ctx, ex, ey, p.color, "");
    ctx.fillStyle = "#e6edf3";
    ctx.font = "600 12px sans-serif";
    ctx.textAlign = "left";
    ctx.textBaseline = "bottom";
    ctx.fillText(p.name, ex + 8, ey - 4);
  }
}

function marker(ctx, sx, sy, color, label) {
  ctx.beginPath();
  ctx.arc(sx, sy, label ? 9 : 4.5, 0, 2 * Math.PI);
  ctx.fillStyle = color;
  ctx.fill();
  ctx.lineWidth = 1.5;
  ctx.strokeStyle = "#0d1117";
  ctx.stroke();
  if (label) {
    ctx.fillStyle = "#0d1117";
    ctx.font = "700 11px sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(label, sx, sy + 0.5);
  }
}

function drawDraft(ctx) {
  const pts = state.draft;
  if (pts.length) {
    const withCursor = state.hover && state.mode === "draw" ? [...pts, [state.hover.x, state.hover.y]] : pts;
    polyline(ctx, withCursor);
    ctx.strokeStyle = "rgba(0,0,0,0.7)";
    ctx.lineWidth = 4;
    ctx.stroke();
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2;
    ctx.setLineDash([6, 4]);
    ctx.stroke();
    ctx.setLineDash([]);
    for (const [x, y] of pts) marker(ctx, ...toScreen(x, y), "#ffffff", "");
  }
  const labels = ["S", "G"];
  state.planPick.forEach(([x, y], i) => marker(ctx, ...toScreen(x, y), "#ffd33d", labels[i]));
}

function yawOf(q) {
  const [x, y, z, w] = q;
  return Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

function drawScouts(ctx) {
  for (const s of state.scouts.values()) {
    if (!s.visible) continue;
    if (s.trail.length > 1) {
      polyline(ctx, s.trail);
      outlinedStroke(ctx, s.color, 2, "rgba(0,0,0,0.55)", 4, { alpha: 0.9 });
    }
    if (!s.pose) continue;
    const [sx, sy] = toScreen(s.pose.p[0], s.pose.p[1]);
    const yaw = yawOf(s.pose.q);
    ctx.save();
    ctx.translate(sx, sy);
    ctx.rotate(-yaw);          // screen y points down: a positive (counter-clockwise) yaw turns left
    ctx.beginPath();
    ctx.moveTo(13, 0); ctx.lineTo(-8, 8); ctx.lineTo(-4, 0); ctx.lineTo(-8, -8); ctx.closePath();
    ctx.fillStyle = s.color;
    ctx.globalAlpha = s.online === false ? 0.55 : 1;
    ctx.fill();
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#0d1117";
    ctx.stroke();
    ctx.restore();
    ctx.fillStyle = "#e6edf3";
    ctx.font = "600 12px sans-serif";
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    ctx.strokeStyle = "rgba(0,0,0,0.8)";
    ctx.lineWidth = 3;
    ctx.strokeText(s.name, sx + 14, sy - 12);
    ctx.fillText(s.name, sx + 14, sy - 12);
  }
}

function drawHover(ctx) {
  const h = state.hover;
  const res = state.meta ? state.meta.res : null;
  if (!h || !res) return;
  const [sx, sy] = toScreen(h.ix * res, (h.iy + 1) * res);
  const size = res * view.scale;
  if (size < 3) return;
  ctx.strokeStyle = "#ffffff";
  ctx.lineWidth = 1.5;
  ctx.strokeRect(sx, sy, size, size);
}
