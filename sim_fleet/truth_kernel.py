"""The truth probe's per-tick measurement compiled (numba): one call per control tick, no Python objects.

Why: :class:`sim_fleet.truth.TruthProbe` runs every control tick beside the scout's own loop (evaluation
only, but it shares the core with the controller). In plain Python its loop over the few contacts, the
four feet and the causal slip state cost about 60 µs of CPU a tick, mostly the interpreter's and the
``tolist`` calls' overhead; compiled it is a few µs plus the call.

:func:`measure_row` is :meth:`TruthProbe._accumulate`, :meth:`~TruthProbe._feet` and
:meth:`~TruthProbe._causal` (the reference, kept: ``TruthProbe(compiled=False)``), expression for
expression and in the same order: scalar IEEE doubles both ways (numba's default, no fast-math, so no
reassociation and no fused multiply-add), ``max(0.0, x)`` written as Python evaluates it (the first
argument unless the second is larger; NaN gives 0.0). Its outputs equal the reference's bit for bit
(``tests/sim_fleet/test_truth_kernel.py``).

The probe's state between ticks is three arrays: ``last_normal`` (4, 3), ``stance_t0`` and ``cond_t0``
(4,), updated in place. Compiled at first use and cached next to this module (``cache=True``:
``__pycache__``); :func:`warm` loads it when a probe is made, so a run does not compile mid-way.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, types

_F1, _F2, _F3 = (types.Array(types.float64, d, "A") for d in (1, 2, 3))
_I1, _I2, _L1 = types.Array(types.int32, 1, "A"), types.Array(types.int32, 2, "A"), types.Array(types.int64, 1, "A")
_B1, _B2 = types.Array(types.boolean, 1, "A"), types.Array(types.boolean, 2, "A")
_SIGNATURE = types.void(
    _F1, types.int64, types.float64, types.int64, _I2, _I1, _F2, _F2, _F2, _F1, _F1, _F2, _F2,
    _L1, _B1, _L1, _L1, _F1, _F2, _F1, _F1,
    _F1, _B1, _F2, _F3, _B2, _F2, _F2, _F2, _F3, _F3, _B2,
)
"""One signature for every layout: MuJoCo's contact fields are strided views into its struct array (and
contiguous for one contact or none); with the layouts left open one compiled function takes them all."""

LIMITS = ("CONTACT_N", "CONE_USAGE", "SLIP_SPEED_MPS", "SLIP_MIN_S", "STANCE_EDGE_S")
"""The slip definition's numbers (:mod:`sim_fleet.truth`'s constants of these names), passed in as the
``limits`` array in this order: they live there (one source), and numba's cache would not see a change of
a global here."""


@njit(cache=True)
def _point_speed(cvel: np.ndarray, body: int, com: np.ndarray, px: float, py: float, pz: float,
                 nx: float, ny: float, nz: float) -> float:  # pragma: no cover (compiled)
    """``TruthProbe._point_speed``: tangential speed of the foot's material point at p."""
    wx, wy, wz = cvel[body, 0], cvel[body, 1], cvel[body, 2]
    vx, vy, vz = cvel[body, 3], cvel[body, 4], cvel[body, 5]
    rx, ry, rz = px - com[0], py - com[1], pz - com[2]
    vx += wy * rz - wz * ry
    vy += wz * rx - wx * rz
    vz += wx * ry - wy * rx
    vdn = vx * nx + vy * ny + vz * nz
    sq = vx * vx + vy * vy + vz * vz - vdn * vdn
    return math.sqrt(sq if sq > 0.0 else 0.0)


@njit(_SIGNATURE, cache=True)
def measure_row(
    limits: np.ndarray, k: int, t: float, ncon: int, con_geom: np.ndarray, con_efc: np.ndarray, con_frame: np.ndarray,
    con_pos: np.ndarray, con_friction: np.ndarray, efc_force: np.ndarray, com: np.ndarray,
    cvel: np.ndarray, geom_xpos: np.ndarray,
    foot_of_geom: np.ndarray, is_trunk: np.ndarray, foot_bodies: np.ndarray, foot_geoms: np.ndarray,
    foot_radius: np.ndarray, last_normal: np.ndarray, stance_t0: np.ndarray, cond_t0: np.ndarray,
    o_t: np.ndarray, o_trunk: np.ndarray, o_fn: np.ndarray, o_force: np.ndarray, o_in: np.ndarray,
    o_usage: np.ndarray, o_speed: np.ndarray, o_sole: np.ndarray, o_cp: np.ndarray, o_cn: np.ndarray,
    o_slip: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """Row ``k`` of a :class:`~sim_fleet.truth.TruthBatch` (the ``o_*`` arrays) from one MuJoCo state
    (the contact arrays sliced to the ``ncon`` active contacts or longer), and the probe's state."""
    contact_n, cone_usage, slip_speed = limits[0], limits[1], limits[2]
    slip_min_s, stance_edge_s = limits[3], limits[4]
    o_t[k] = t
    # per foot: fn, force xyz, fn-weighted pos xyz, normal xyz, mu (TruthProbe._accumulate)
    acc = np.zeros((4, 11))
    trunk = False
    for c in range(ncon):
        g1, g2 = con_geom[c, 0], con_geom[c, 1]
        if is_trunk[g1] or is_trunk[g2]:
            trunk = True
        i = foot_of_geom[g2]
        sign = 1.0
        if i < 0:
            i = foot_of_geom[g1]
            sign = -1.0
        a = con_efc[c]
        if i < 0 or a < 0:
            continue
        f0, f1, f2, f3 = efc_force[a], efc_force[a + 1], efc_force[a + 2], efc_force[a + 3]
        mu1, mu2 = con_friction[c, 0], con_friction[c, 1]
        fn = f0 + f1 + f2 + f3  # pyramidal cone, condim 3
        t1 = (f0 - f1) * mu1
        t2 = (f2 - f3) * mu2
        fr = con_frame[c]
        nx, ny, nz, ax, ay, az, bx, by, bz = fr[0], fr[1], fr[2], fr[3], fr[4], fr[5], fr[6], fr[7], fr[8]
        px, py, pz = con_pos[c, 0], con_pos[c, 1], con_pos[c, 2]
        s = acc[i]
        s[0] += fn
        s[1] += sign * (fn * nx + t1 * ax + t2 * bx)
        s[2] += sign * (fn * ny + t1 * ay + t2 * by)
        s[3] += sign * (fn * nz + t1 * az + t2 * bz)
        s[4] += fn * px
        s[5] += fn * py
        s[6] += fn * pz
        s[7] += sign * fn * nx
        s[8] += sign * fn * ny
        s[9] += sign * fn * nz
        s[10] += fn * mu1
    o_trunk[k] = trunk
    # TruthProbe._feet
    for i in range(4):
        s = acc[i]
        fn = s[0]
        o_fn[k, i] = fn
        o_force[k, i, 0] = s[1]
        o_force[k, i, 1] = s[2]
        o_force[k, i, 2] = s[3]
        o_in[k, i] = fn > contact_n
        if fn <= 0.0:
            o_usage[k, i] = 0.0
            o_speed[k, i] = 0.0
            for j in range(3):
                o_cp[k, i, j] = math.nan
                o_cn[k, i, j] = math.nan
            nx, ny, nz = last_normal[i, 0], last_normal[i, 1], last_normal[i, 2]
            r = foot_radius[i]
            g = foot_geoms[i]
            cx, cy, cz = geom_xpos[g, 0], geom_xpos[g, 1], geom_xpos[g, 2]
            o_sole[k, i] = _point_speed(cvel, foot_bodies[i], com, cx - r * nx, cy - r * ny, cz - r * nz,
                                        nx, ny, nz)
            continue
        px, py, pz = s[4] / fn, s[5] / fn, s[6] / fn
        nx, ny, nz = s[7], s[8], s[9]
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        fx, fy, fz = s[1], s[2], s[3]
        fdn = fx * nx + fy * ny + fz * nz
        sq = fx * fx + fy * fy + fz * fz - fdn * fdn
        ft = math.sqrt(sq if sq > 0.0 else 0.0)
        mu_fn = s[10]
        o_usage[k, i] = ft / (1e-12 if mu_fn < 1e-12 else mu_fn)  # s[10] = mu * fn
        sp = _point_speed(cvel, foot_bodies[i], com, px, py, pz, nx, ny, nz)
        o_speed[k, i] = sp
        o_sole[k, i] = sp
        last_normal[i, 0], last_normal[i, 1], last_normal[i, 2] = nx, ny, nz
        o_cp[k, i, 0], o_cp[k, i, 1], o_cp[k, i, 2] = px, py, pz
        o_cn[k, i, 0], o_cn[k, i, 1], o_cn[k, i, 2] = nx, ny, nz
    # TruthProbe._causal
    for i in range(4):
        if not o_in[k, i]:
            stance_t0[i] = math.nan
            cond_t0[i] = math.nan
            o_slip[k, i] = False
            continue
        if math.isnan(stance_t0[i]):
            stance_t0[i] = t
        if o_usage[k, i] > cone_usage or o_speed[k, i] > slip_speed:
            if math.isnan(cond_t0[i]):
                cond_t0[i] = t
            o_slip[k, i] = (t - stance_t0[i] >= stance_edge_s - 1e-9) and (t - cond_t0[i] >= slip_min_s - 1e-9)
        else:
            cond_t0[i] = math.nan
            o_slip[k, i] = False


def warm() -> float:
    """Run :func:`measure_row` once on an empty state (it is compiled, or loaded from the cache, when
    this module is imported: its signature is explicit); returns the seconds it took."""
    t0 = time.perf_counter()
    n, i32 = 1, np.int32
    measure_row(np.zeros(len(LIMITS)), 0, 0.0, 0, np.zeros((0, 2), i32), np.zeros(0, i32), np.zeros((0, 9)),
                np.zeros((0, 3)), np.zeros((0, 5)), np.zeros(0), np.zeros(3), np.zeros((1, 6)), np.zeros((1, 3)),
                np.full(1, -1, np.int64), np.zeros(1, bool), np.zeros(4, np.int64), np.zeros(4, np.int64),
                np.zeros(4), np.zeros((4, 3)), np.zeros(4), np.zeros(4),
                np.zeros(n), np.zeros(n, bool), np.zeros((n, 4)), np.zeros((n, 4, 3)), np.zeros((n, 4), bool),
                np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4, 3)), np.zeros((n, 4, 3)),
                np.zeros((n, 4), bool))
    return time.perf_counter() - t0
