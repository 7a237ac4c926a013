// The map raster: fetched over the mission bounds (format=npy), colour-mapped 1 px per cell into an
// offscreen canvas that the renderer draws scaled with smoothing off. Refreshes are throttled (at most
// one every MIN_INTERVAL_MS, the last request always wins) so a burst of live tile events costs a
// couple of fetches, never a queue of them.

import { COLORMAPS, LUT_SIZE } from "../colormaps.js";
import * as api from "./api.js";
import { emit, rasterKey, state } from "./state.js";
import { toMission, view } from "./view.js";

const MIN_INTERVAL_MS = 500;   // ≤ 2 refreshes per second
// Above this many cells only the view is fetched (1 M cells = 4 MB of float32 per refresh); a slow link
// can lower it with the page's ?max_cells= parameter.
const WHOLE_MAP_MAX_CELLS = Number(new URLSearchParams(location.search).get("max_cells")) || 1_000_000;
const VIEW_MARGIN = 0.5;                 // the fetched box extends the view by half its size per side
let inflight = false;
let pending = false;
let urgent = false;
let timer = null;
let lastStart = -Infinity;
let tooLarge = false;          // the last refresh found the view too large to fetch
let fetchedView = "";          // the view (viewKey) the last raster box was chosen for

function viewKey() {
  return [view.cx, view.cy, view.scale, view.width, view.height].join(",");
}

/**
 * Ask for a re-fetch of mission meta and raster. `immediate` (a control changed) skips the throttle
 * wait; live tile events pass false.
 */
export function scheduleRefresh(immediate = false) {
  pending = true;
  if (immediate) {
    urgent = true;
    if (timer !== null) { clearTimeout(timer); timer = null; }
  }
  pump();
}

/** True while a refresh is waiting or running (tests wait for it to settle). */
export function busy() {
  return inflight || pending || timer !== null;
}

function pump() {
  if (inflight || timer !== null || !pending) return;
  const wait = urgent ? 0 : Math.max(0, lastStart + MIN_INTERVAL_MS - performance.now());
  timer = setTimeout(run, wait);
}

async function run() {
  timer = null;
  pending = false;
  urgent = false;
  inflight = true;
  lastStart = performance.now();
  try {
    await refresh();
  } catch (err) {
    console.error("map refresh failed", err);
    emit("error", `map: ${err.message}`);
  } finally {
    inflight = false;
    pump();
  }
}

async function refresh() {
  const m = state.mission;
  if (!m) return;
  const key = rasterKey();
  let meta;
  try {
    meta = await api.missionMeta(m);
  } catch (err) {
    if (err.status === 404) {
      state.meta = null;
      state.raster = null;
      state.waiting = `Mission “${m}” has no data yet: waiting for its first tile delta…`;
      emit("meta", null);
      emit("raster");
      return;
    }
    throw err;
  }
  if (state.mission !== m) return;
  state.meta = meta;
  emit("meta", meta);
  if (!meta.bounds) {
    state.raster = null;
    state.waiting = `Mission “${m}” has no known cell yet.`;
    emit("raster");
    return;
  }
  // Smoothing spreads values up to 3σ beyond the known cells: widen the box so the halo is drawn.
  const pad = state.smooth > 0 ? Math.ceil(3 * state.smooth) * meta.res : 0;
  const b = meta.bounds;
  let bbox = [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad];
  let partial = false;
  tooLarge = false;
  fetchedView = viewKey();
  if (cellsIn(bbox, meta.res) > WHOLE_MAP_MAX_CELLS) {
    // a large map: fetch what is in view (plus a margin for panning), again when the view leaves it
    partial = true;
    bbox = intersect(bbox, viewBox(VIEW_MARGIN));
    if (!bbox || cellsIn(bbox, meta.res) > WHOLE_MAP_MAX_CELLS) {
      tooLarge = true;
      state.raster = null;
      state.waiting = bbox ? "Zoom in to draw the map: the view holds more cells than one raster request may." : "";
      emit("raster");
      return;
    }
  }
  const r = await api.layerRaster(m, state.layer, {
    stat: state.stat, smooth: state.smooth, bbox, agent: state.agentView || null,
  });
  if (rasterKey() !== key) { pending = true; return; }   // the controls changed meanwhile: fetch again
  const previous = state.raster;
  const raster = { ...r, layer: state.layer, stat: state.stat, smooth: state.smooth, agent: state.agentView,
    box: bbox, partial };
  const [lo, hi] = dataRange(raster.data);
  const sameView = previous && previous.layer === raster.layer && previous.stat === raster.stat;
  if (state.lockRange && sameView && previous.vmin !== null) {
    raster.vmin = previous.vmin;
    raster.vmax = previous.vmax;
  } else {
    raster.vmin = lo;
    raster.vmax = hi;
  }
  raster.dataMin = lo;
  raster.dataMax = hi;
  raster.image = colourize(raster, state.cmap);
  state.raster = raster;
  state.waiting = "";
  state.counters.rasters += 1;
  emit("raster");
}

function cellsIn(box, res) {
  return Math.max(0, (box[2] - box[0]) / res) * Math.max(0, (box[3] - box[1]) / res);
}

function intersect(a, b) {
  const out = [Math.max(a[0], b[0]), Math.max(a[1], b[1]), Math.min(a[2], b[2]), Math.min(a[3], b[3])];
  return out[0] < out[2] && out[1] < out[3] ? out : null;
}

/** The mission box on screen, grown by `margin` × its size on every side. */
function viewBox(margin) {
  const [x0, y1] = toMission(0, 0);
  const [x1, y0] = toMission(view.width, view.height);
  const mx = (x1 - x0) * margin;
  const my = (y1 - y0) * margin;
  return [x0 - mx, y0 - my, x1 + mx, y1 + my];
}

/** A large map fetched in parts: fetch again once the view leaves the part on screen. */
export function checkViewCoverage() {
  const r = state.raster;
  if (!state.meta || !state.meta.bounds || busy()) return;
  if (r ? !r.partial : !tooLarge) return;
  if (viewKey() === fetchedView) return;   // nothing moved since that fetch
  const inView = intersect(viewBox(0), state.meta.bounds);
  if (!inView) return;
  if (!r) { scheduleRefresh(false); return; }
  const [a, b] = [r.box, inView];
  if (b[0] < a[0] || b[1] < a[1] || b[2] > a[2] || b[3] > a[3]) scheduleRefresh(false);
}

/** Finite min and max of the data, [null, null] when no cell is known. */
export function dataRange(data) {
  let lo = Infinity;
  let hi = -Infinity;
  for (let i = 0; i < data.length; i++) {
    const v = data[i];
    if (v < lo) lo = v;        // NaN compares false both ways: skipped
    if (v > hi) hi = v;
  }
  return lo <= hi ? [lo, hi] : [null, null];
}

/** The colour range actually used: a flat raster gets a small symmetric span so it still reads. */
export function effectiveRange(raster) {
  let { vmin, vmax } = raster;
  if (vmin === null || vmax === null) return [0, 1];
  if (vmax - vmin <= Math.abs(vmax) * 1e-12) {
    const half = Math.max(Math.abs(vmin) * 0.05, 0.5 * (raster.stat === "rate" ? 0.1 : 1));
    return [vmin - half, vmax + half];
  }
  return [vmin, vmax];
}

/** RGB of value `v` in [lo, hi] from colour map `cmap`. */
export function colourOf(v, lo, hi, cmap) {
  const lut = COLORMAPS[cmap] || COLORMAPS.viridis;
  const t = Math.min(1, Math.max(0, (v - lo) / (hi - lo)));
  const i = Math.round(t * (LUT_SIZE - 1)) * 3;
  return [lut[i], lut[i + 1], lut[i + 2]];
}

/** An nx × ny canvas, north-up (image row 0 = highest y), unknown cells transparent. */
export function colourize(raster, cmap) {
  const [ny, nx] = raster.shape;
  const canvas = document.createElement("canvas");
  canvas.width = Math.max(nx, 1);
  canvas.height = Math.max(ny, 1);
  if (nx === 0 || ny === 0) return canvas;
  const ctx = canvas.getContext("2d");
  const img = ctx.createImageData(nx, ny);
  const px = img.data;
  const lut = COLORMAPS[cmap] || COLORMAPS.viridis;
  const [lo, hi] = effectiveRange(raster);
  const span = hi - lo;
  const top = LUT_SIZE - 1;
  const d = raster.data;
  for (let r = 0; r < ny; r++) {
    const out = (ny - 1 - r) * nx * 4;
    const row = r * nx;
    for (let c = 0; c < nx; c++) {
      const v = d[row + c];
      const o = out + c * 4;
      if (Number.isNaN(v)) { px[o + 3] = 0; continue; }
      const t = (v - lo) / span;
      const i = Math.round((t < 0 ? 0 : t > 1 ? 1 : t) * top) * 3;
      px[o] = lut[i];
      px[o + 1] = lut[i + 1];
      px[o + 2] = lut[i + 2];
      px[o + 3] = 255;
    }
  }
  ctx.putImageData(img, 0, 0);
  return canvas;
}

/** Re-colour the raster on screen (colour map or lock changed) without fetching it again. */
export function recolour() {
  if (!state.raster) return;
  if (!state.lockRange) {
    state.raster.vmin = state.raster.dataMin;
    state.raster.vmax = state.raster.dataMax;
  }
  state.raster.image = colourize(state.raster, state.cmap);
  emit("raster");
}

/** The raster value at mission point (x, y), NaN when unknown or off the raster. */
export function valueAt(x, y) {
  const r = state.raster;
  if (!r || !r.shape[0]) return NaN;
  const c = Math.floor((x - r.origin[0]) / r.res);
  const row = Math.floor((y - r.origin[1]) / r.res);
  if (c < 0 || row < 0 || c >= r.shape[1] || row >= r.shape[0]) return NaN;
  return r.data[row * r.shape[1] + c];
}
