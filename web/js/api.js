// REST client of the fusion server (docs/design.md "REST API"); every path is relative to the page, so the
// dashboard also works behind a reverse proxy that mounts the server under a sub-path.

const BASE = "api/v1";

/**
 * An HTTP answer that is not 2xx. ``message`` is the server's ``detail`` (what went wrong, in words: the
 * part an operator can act on); ``error`` the class name of ErrorBody.error ("PathInputError"), kept for
 * code that branches on it; ``status`` the HTTP status.
 */
export class ApiError extends Error {
  constructor(status, message, error = null) {
    super(message);
    this.status = status;
    this.error = error;
  }
}

/** ErrorBody.detail as one line: a string as is, a validation list as "loc: msg; loc: msg". */
export function detailText(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => (d && typeof d === "object" && "msg" in d
      ? `${(d.loc || []).join(".")}: ${d.msg}` : JSON.stringify(d))).join("; ");
  }
  return JSON.stringify(detail);
}

async function check(resp) {
  if (resp.ok) return resp;
  let message = `${resp.status} ${resp.statusText}`;
  let error = null;
  try {
    const body = await resp.json();
    if (body && typeof body.error === "string") error = body.error;
    if (body && body.detail !== undefined && body.detail !== null && body.detail !== "") message = detailText(body.detail);
    else if (error) message = error;
  } catch (_) { /* not JSON: keep the status line */ }
  throw new ApiError(resp.status, message, error);
}

async function getJson(path, params) {
  const url = params ? `${path}?${new URLSearchParams(params)}` : path;
  return (await check(await fetch(url, { cache: "no-store" }))).json();
}

async function postJson(path, body) {
  const resp = await fetch(path, {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  return (await check(resp)).json();
}

const mission = (m) => `${BASE}/missions/${encodeURIComponent(m)}`;

export const listMissions = () => getJson(`${BASE}/missions`);
export const missionMeta = (m) => getJson(mission(m));
export const cell = (m, x, y) => getJson(`${mission(m)}/cell`, { x: String(x), y: String(y) });
export const agents = (m, trailMax = 2000) => getJson(`${mission(m)}/agents`, { trail_max: String(trailMax) });
export const evaluatePath = (m, body) => postJson(`${mission(m)}/paths/evaluate`, body);
export const comparePaths = (m, body) => postJson(`${mission(m)}/paths/compare`, body);
export const planPath = (m, body) => postJson(`${mission(m)}/paths/plan`, body);
export const openapi = () => getJson("openapi.json");
export const liveUrl = (m) => {
  const url = new URL(`${mission(m)}/live`, document.baseURI);
  url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
  return url.href;
};

/**
 * One statistic of one layer as a float32 raster (format=npy: a quarter of the JSON's bytes, no parsing
 * of millions of numbers). Returns {origin:[x0,y0], res, shape:[ny,nx], data: Float32Array (row 0 = lowest
 * y, NaN unknown), version}.
 */
export async function layerRaster(m, layer, { stat, smooth, bbox, agent }) {
  const params = { stat, smooth: String(smooth), format: "npy" };
  if (bbox) params.bbox = bbox.map((v) => String(v)).join(",");
  if (agent) params.agent = agent;
  const resp = await check(await fetch(`${mission(m)}/layers/${encodeURIComponent(layer)}?${new URLSearchParams(params)}`,
    { cache: "no-store" }));
  const { shape, data } = parseNpy(await resp.arrayBuffer());
  const origin = (resp.headers.get("X-Raster-Origin") || "0,0").split(",").map(Number);
  const res = Number(resp.headers.get("X-Raster-Res"));
  const version = Number(resp.headers.get("X-Map-Version") || 0);
  return { origin, res, shape: shape.length === 2 ? shape : [0, 0], data, version };
}

/** A float32 little-endian, C-order .npy file (what the server writes) → {shape, data}. */
export function parseNpy(buffer) {
  const bytes = new Uint8Array(buffer);
  if (bytes.length < 10 || bytes[0] !== 0x93 || String.fromCharCode(...bytes.subarray(1, 6)) !== "NUMPY") {
    throw new Error("not a .npy file");
  }
  const view = new DataView(buffer);
  const major = bytes[6];
  const headerLen = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder("latin1").decode(bytes.subarray(start, start + headerLen));
  if (!/'descr':\s*'<f4'/.test(header)) throw new Error(`unsupported npy dtype: ${header}`);
  if (/'fortran_order':\s*True/.test(header)) throw new Error("fortran-order npy is not supported");
  const shapeText = /'shape':\s*\(([^)]*)\)/.exec(header);
  const shape = shapeText ? shapeText[1].split(",").map((s) => s.trim()).filter(Boolean).map(Number) : [];
  const count = shape.reduce((a, b) => a * b, 1);
  const offset = start + headerLen;
  // numpy pads the header to a multiple of 64 bytes, so the view is aligned; copy if it ever is not.
  const data = offset % 4 === 0 ? new Float32Array(buffer, offset, count)
    : new Float32Array(buffer.slice(offset, offset + count * 4));
  return { shape, data };
}

// ---- exploration (js/tasks.js) ----

export const tasks = (m) => getJson(`${mission(m)}/tasks`);
export const coverage = (m, blockM) => getJson(`${mission(m)}/coverage`, { block_m: String(blockM) });
/** PUT an operator override: target [x, y] sends the scout there, null clears it. */
export async function putTask(m, agent, target) {
  const resp = await fetch(`${mission(m)}/tasks/${encodeURIComponent(agent)}`, {
    method: "PUT", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ target }),
  });
  return (await check(resp)).json();
}
