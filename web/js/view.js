// The view transform between the mission frame (metres, +x east/right, +y north/up) and the canvas
// (CSS pixels, origin top-left). Zoom keeps the mission point under the cursor fixed.

export const view = {
  cx: 0,          // mission x (m) at the canvas centre
  cy: 0,          // mission y (m) at the canvas centre
  scale: 40,      // CSS pixels per metre
  width: 1,       // canvas size, CSS pixels
  height: 1,
  fitted: false,  // true once fitted to a mission's bounds (the first raster fits the view)
  auto: true,     // follow the map: refit when it grows or the canvas resizes, until the user zooms or pans
};

const MIN_SCALE = 0.01;
const MAX_SCALE = 4000;

/** Mission (x, y) in metres → canvas CSS pixels. */
export function toScreen(x, y) {
  return [view.width / 2 + (x - view.cx) * view.scale, view.height / 2 - (y - view.cy) * view.scale];
}

/** Canvas CSS pixels → mission (x, y) in metres. */
export function toMission(px, py) {
  return [view.cx + (px - view.width / 2) / view.scale, view.cy - (py - view.height / 2) / view.scale];
}

/** Multiply the scale by `factor`, keeping the mission point under canvas pixel (px, py) in place. */
export function zoomAt(factor, px = view.width / 2, py = view.height / 2) {
  view.auto = false;
  const [mx, my] = toMission(px, py);
  view.scale = Math.min(MAX_SCALE, Math.max(MIN_SCALE, view.scale * factor));
  // solve toScreen(mx, my) == (px, py) for the new centre
  view.cx = mx - (px - view.width / 2) / view.scale;
  view.cy = my + (py - view.height / 2) / view.scale;
}

/** Move the map by (dx, dy) CSS pixels (the map follows the pointer). */
export function panBy(dx, dy) {
  view.auto = false;
  view.cx -= dx / view.scale;
  view.cy += dy / view.scale;
}

/**
 * Show the box [xmin, ymin, xmax, ymax] (m) inside the canvas less `pad` (CSS px per side), centred
 * in that free area.
 */
export function fitBox(box, pad = { left: 48, right: 48, top: 48, bottom: 48 }) {
  const [xmin, ymin, xmax, ymax] = box;
  const w = Math.max(xmax - xmin, 1e-6);
  const h = Math.max(ymax - ymin, 1e-6);
  const availW = Math.max(view.width - pad.left - pad.right, 50);
  const availH = Math.max(view.height - pad.top - pad.bottom, 50);
  view.scale = Math.min(MAX_SCALE, Math.max(MIN_SCALE, Math.min(availW / w, availH / h)));
  // the free area's centre, in canvas pixels, shows the box's centre
  const fx = pad.left + availW / 2;
  const fy = pad.top + availH / 2;
  view.cx = (xmin + xmax) / 2 - (fx - view.width / 2) / view.scale;
  view.cy = (ymin + ymax) / 2 + (fy - view.height / 2) / view.scale;
  view.fitted = true;
  view.auto = true;
}
