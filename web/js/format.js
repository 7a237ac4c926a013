// Number formatting shared by the legend, the readout and the path table.

/** A value for a human: 4 significant digits, integers as is, "—" for unknown. */
export function fmt(value, digits = 4) {
  if (value === null || value === undefined || Number.isNaN(value)) return "—";
  if (Number.isInteger(value)) return String(value);
  const a = Math.abs(value);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return value.toExponential(digits - 1);
  return String(Number(value.toPrecision(digits)));
}

/** A share 0..1 as a percentage. */
export function pct(value) {
  return value === null || value === undefined ? "—" : `${(100 * value).toFixed(1)} %`;
}

/** Unit of a statistic of a layer: counts have their own, the rest the layer's unit (from mission meta). */
export function statUnit(layer, stat, meta) {
  if (stat === "n") return "observations";
  if (stat === "footholds") return "footholds";
  if (stat === "events") return "slip events";
  if (stat === "rate") return "events / foothold";
  const unit = meta && meta.layer_info && meta.layer_info[layer] ? meta.layer_info[layer].unit : "";
  return unit === "1" ? "1 (dimensionless)" : unit;
}

export const LAYER_NAMES = {
  elevation: "Elevation", slip: "Slip", cot: "CoT", giim: "GIIM", giam: "GIAM",
};

export const STAT_NAMES = {
  mean: "mean", std: "std (roughness)", n: "observations n", min: "min", max: "max",
  footholds: "footholds", events: "slip events", rate: "slip rate",
};

/** A "nice" step (1, 2 or 5 × 10^k) close to `raw`. */
export function niceStep(raw) {
  if (!(raw > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(raw));
  const f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}

/** Metres for an axis label: no trailing float noise. */
export function fmtMetres(v, step) {
  const decimals = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return (Math.abs(v) < step / 1e6 ? 0 : v).toFixed(decimals);
}
