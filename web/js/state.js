// The page's one state object, and a tiny event bus between the modules. Modules write their own part
// and emit an event; the renderer redraws on the next animation frame. Tests read it through
// window.scoutmap (read-only by convention).

export const state = {
  mission: null,          // mission id shown
  meta: null,             // GET /missions/{m} (res, bounds, layer_info, agents, version)
  waiting: "",            // why nothing is drawn (no mission yet, empty map), "" when drawn
  layer: "elevation",
  stat: "mean",
  agentView: "",          // "" = fused map, else one agent's contributions
  smooth: 0,              // Gaussian σ (cells), a read-time view
  cmap: "viridis",
  lockRange: false,
  raster: null,           // {origin, res, shape, data, version, vmin, vmax, layer, stat, smooth, agent, image}
  mode: "navigate",       // map click: navigate | draw | plan
  hover: null,            // {x, y, ix, iy} under the cursor (mission frame)
  cell: null,             // the last GET cell answer shown in the readout
  scouts: new Map(),      // name -> {name, color, visible, pose, t, online, trail: [[x, y], ...]}
  paths: [],              // [{name, points, color, visible, planned, evaluation, rank}]
  draft: [],              // waypoints of the path being drawn
  planPick: [],           // start (and goal) of the route being planned
  width: 0.5,             // corridor width (m)
  weights: {},            // cost weights (evaluate / compare / plan)
  conn: "connecting",     // connecting | connected | reconnecting
  counters: { rasters: 0, renders: 0, wsMessages: 0, tileEvents: 0, agentEvents: 0, cells: 0, compares: 0 },
};

const handlers = new Map();

/** Subscribe to a named event ("raster", "scouts", "paths", "meta", "view", "conn", "hover"). */
export function on(name, fn) {
  if (!handlers.has(name)) handlers.set(name, []);
  handlers.get(name).push(fn);
}

export function emit(name, detail) {
  for (const fn of handlers.get(name) || []) {
    try { fn(detail); } catch (err) { console.error(`handler of ${name} failed`, err); }
  }
}

/** A key that changes whenever the raster on screen must be fetched again. */
export function rasterKey() {
  return [state.mission, state.layer, state.stat, state.agentView, state.smooth].join("|");
}
