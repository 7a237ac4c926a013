"""Ground truth of a simulated scout: true base pose, true contact points, slip labels.

Read after ``mj_step2`` (or ``mj_step``): then the contact list, the constraint forces and ``cvel``
describe the same (pre-integration) state. ``mj_contactForce`` gives the force in the contact frame
(normal from geom1 to geom2); the force on the foot is flipped when the foot is geom1.

Slip (docs/estimators.md §1): a foot slips when it is in contact (normal force > 1 N) and either uses
more than 95 % of its friction cone or its **contact point** moves tangentially faster than 5 cm/s, for
at least 20 ms; the first and last 20 ms of a stance are ignored.

- ``TruthBatch.slip`` is the causal label (known at that sample: the condition has held for 20 ms and
  the stance is at least 20 ms old; it cannot know whether the stance ends within 20 ms);
- ``label_slips`` is the reference label over a whole run (backdates each slip to its onset and drops
  the last 20 ms of each stance); ``save_truth`` stores both (``slip_causal``, ``slip``).

Slip **events**, the unit the detector is scored on (``sim_fleet.evaluate``), are per stance, not per
sample (docs/design.md, the paper's check "slip events corresponded to displacements > 0.02 m"):

- a *stance* of a foot is a run of samples in contact (``in_contact``) in which contact losses shorter
  than :data:`STANCE_GAP_S` (60 ms) are bridged: a sliding foot chatters, losing and regaining contact
  every few ms, and that is still one stance (a swing lasts 0.28 s, at least 0.17 s when cut short);
- its *slide* is the time integral of ``sole_speed``, the tangential speed (with respect to the contact
  normal) of the foot's **material point at the contact**, ``v_centre + ω × (p_contact - p_centre)``
  from MuJoCo's ``cvel``: a rolling sphere's contact point is momentarily at rest, so rolling adds
  nothing, only sliding does. In a bridged gap (no contact) the point is the sphere's lowest one along
  the latest contact normal: a sliding foot hops (MuJoCo's pyramidal friction cone pushes it up while it
  slides; a ball launched without spin spends about a quarter of its slide in the air) and slides on
  through the hops. The integral is the sum of ``sole_speed · dt`` over the stance's samples (``dt`` the
  control period);
- the stance is a *slip event* when its slide exceeds :data:`SLIP_SLIDE_M` (2 cm).

``truth_stances`` computes them (foot, t_start, t_end, slide_m per stance); ``save_truth`` stores them
in the truth file (``stance_*`` arrays).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from sim_fleet.robots.info import RobotInfo

CONTACT_N = 1.0  # N, normal force above which a foot is in contact (ground truth)
CONE_USAGE = 0.95  # share of the friction cone that counts as slipping
SLIP_SPEED_MPS = 0.05  # contact-point tangential speed that counts as slipping
SLIP_MIN_S = 0.02  # the condition must hold this long
STANCE_EDGE_S = 0.02  # ignored at both ends of a stance
STANCE_GAP_S = 0.06
"""Slip-event definition: contact losses shorter than this (s) are bridged into one stance."""
SLIP_SLIDE_M = 0.02
"""Slip-event definition: a stance whose slide (m) exceeds this is a slip event."""
STANCE_FIELDS = ("stance_foot", "stance_t_start_s", "stance_t_end_s", "stance_slide_m")
"""The stance table's arrays in a truth file."""


@dataclass
class TruthBatch:
    """Ground truth of N control ticks (the frames' times). World = mission frame. Feet FL FR RL RR."""

    t: np.ndarray  # (N,) s
    base_p: np.ndarray  # (N, 3) m, world
    base_q: np.ndarray  # (N, 4) quaternion (x, y, z, w)
    base_v: np.ndarray  # (N, 3) m/s, world
    base_w: np.ndarray  # (N, 3) rad/s, base frame
    contact_p: np.ndarray  # (N, 4, 3) m, world contact point (force-weighted), NaN without contact
    contact_n: np.ndarray  # (N, 4, 3) unit ground normal at the contact (upward), NaN without contact
    normal_force: np.ndarray  # (N, 4) N
    force: np.ndarray  # (N, 4, 3) N, total ground force on the foot, world
    cone_usage: np.ndarray  # (N, 4) |f_t| / (mu f_n); 0 without contact
    slip_speed: np.ndarray  # (N, 4) m/s, tangential speed of the contact point
    sole_speed: np.ndarray  # (N, 4) m/s, slip_speed in contact; without, the same at the foot's lowest point
    in_contact: np.ndarray  # (N, 4) bool, normal force > CONTACT_N
    slip: np.ndarray  # (N, 4) bool, causal slip label (module docstring)
    trunk_contact: np.ndarray  # (N,) bool, a base / trunk geom touches the terrain

    @classmethod
    def empty(cls, n: int) -> TruthBatch:
        return cls(
            t=np.zeros(n), base_p=np.zeros((n, 3)), base_q=np.zeros((n, 4)), base_v=np.zeros((n, 3)),
            base_w=np.zeros((n, 3)), contact_p=np.full((n, 4, 3), np.nan),
            contact_n=np.full((n, 4, 3), np.nan), normal_force=np.zeros((n, 4)),
            force=np.zeros((n, 4, 3)), cone_usage=np.zeros((n, 4)), slip_speed=np.zeros((n, 4)),
            sole_speed=np.zeros((n, 4)),
            in_contact=np.zeros((n, 4), dtype=bool), slip=np.zeros((n, 4), dtype=bool),
            trunk_contact=np.zeros(n, dtype=bool),
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])


def concat(batches: Sequence[TruthBatch]) -> TruthBatch:
    """One batch holding all samples of ``batches`` in order."""
    if not batches:
        return TruthBatch.empty(0)
    return TruthBatch(**{f.name: np.concatenate([getattr(b, f.name) for b in batches])
                         for f in fields(TruthBatch)})


class TruthProbe:
    """Measures the per-foot contact truth of a MuJoCo state; holds the causal slip state."""

    def __init__(self, model: mujoco.MjModel, info: RobotInfo, compiled: bool = True) -> None:
        self.model = model
        self.compiled = compiled
        """Measure with the compiled kernel (:mod:`sim_fleet.truth_kernel`, the default: a few µs a tick)
        or with the plain-Python reference below (the same numbers bit for bit, about 60 µs)."""
        self.info = info
        self.foot_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        for i, g in enumerate(info.foot_geoms):
            self.foot_of_geom[g] = i
        # base / trunk geoms: geoms of the base body and of bodies welded to it
        welded = {info.base_body}
        for b in range(model.nbody):
            if model.body_parentid[b] in welded and model.body_jntnum[b] == 0 and b != 0:
                welded.add(b)
        self.is_trunk = np.isin(model.geom_bodyid, sorted(welded))
        self.root_body = int(model.body_rootid[info.base_body])
        self._foot_of_geom: list[int] = self.foot_of_geom.tolist()
        self._is_trunk: list[bool] = self.is_trunk.tolist()
        self._foot_bodies: list[int] = info.foot_bodies.tolist()
        self._foot_geom_ids: list[int] = info.foot_geoms.tolist()
        self._foot_radius: list[float] = [float(model.geom_size[g, 0]) for g in self._foot_geom_ids]
        self._last_normal = [(0.0, 0.0, 1.0)] * 4  # each foot's latest contact normal (up before any)
        self._stance_t0 = [math.nan] * 4  # s, start of the current stance
        self._cond_t0 = [math.nan] * 4  # s, start of the current slip condition
        if compiled:
            from sim_fleet import truth_kernel  # numba: imported (and the kernel loaded) only when used

            self._kernel = truth_kernel.measure_row
            self._k_limits = np.array([CONTACT_N, CONE_USAGE, SLIP_SPEED_MPS, SLIP_MIN_S, STANCE_EDGE_S])  # LIMITS
            # the compiled path's state and constants, arrays (the same values as the lists above)
            self._k_last_normal = np.array(self._last_normal, dtype=np.float64)
            self._k_stance_t0 = np.full(4, math.nan)
            self._k_cond_t0 = np.full(4, math.nan)
            self._k_foot_of_geom = np.ascontiguousarray(self.foot_of_geom, dtype=np.int64)
            self._k_is_trunk = np.ascontiguousarray(self.is_trunk, dtype=np.bool_)
            self._k_foot_bodies = np.asarray(self._foot_bodies, dtype=np.int64)
            self._k_foot_geoms = np.asarray(self._foot_geom_ids, dtype=np.int64)
            self._k_foot_radius = np.asarray(self._foot_radius, dtype=np.float64)

    def measure(self, data: mujoco.MjData, out: TruthBatch, k: int, t: float) -> None:
        """Fill the contact fields of row k of ``out`` from ``data`` (after mj_step2; t: the state's
        time, i.e. ``data.time`` before the step advanced it)."""
        if self.compiled:
            con = data.contact
            self._kernel(self._k_limits, k, t, data.ncon, con.geom, con.efc_address, con.frame, con.pos, con.friction,
                         data.efc_force, data.subtree_com[self.root_body], data.cvel, data.geom_xpos,
                         self._k_foot_of_geom, self._k_is_trunk, self._k_foot_bodies, self._k_foot_geoms,
                         self._k_foot_radius, self._k_last_normal, self._k_stance_t0, self._k_cond_t0,
                         out.t, out.trunk_contact, out.normal_force, out.force, out.in_contact, out.cone_usage,
                         out.slip_speed, out.sole_speed, out.contact_p, out.contact_n, out.slip)
            return
        self._measure_reference(data, out, k, t)

    def _measure_reference(self, data: mujoco.MjData, out: TruthBatch, k: int, t: float) -> None:
        """The plain-Python measurement (the compiled kernel's reference): plain floats over the few
        contacts, faster than numpy for 1-8 contacts."""
        out.t[k] = t
        acc, out.trunk_contact[k] = self._accumulate(data)
        self._feet(data, acc, out, k)
        self._causal(out, k, t)

    def _accumulate(self, data: mujoco.MjData) -> tuple[list[list[float]], bool]:
        """Per foot: normal force, total force (xyz), force-weighted position (xyz), force-weighted
        normal (xyz) and friction; and whether a trunk geom touches anything."""
        ncon = data.ncon
        trunk = False
        # per foot accumulators: fn, force xyz, fn-weighted pos xyz, normal xyz, mu
        acc = [[0.0] * 11 for _ in range(4)]
        if ncon:
            con = data.contact
            fog, trk = self._foot_of_geom, self._is_trunk
            geoms = con.geom[:ncon].tolist()
            adrs = con.efc_address[:ncon].tolist()
            efc = data.efc_force
            frames = con.frame[:ncon]
            for c in range(ncon):
                g1, g2 = geoms[c]
                if trk[g1] or trk[g2]:
                    trunk = True
                i = fog[g2]
                sign = 1.0
                if i < 0:
                    i = fog[g1]
                    sign = -1.0
                a = adrs[c]
                if i < 0 or a < 0:
                    continue
                f0, f1, f2, f3 = efc[a:a + 4].tolist()
                mu1, mu2 = con.friction[c, 0:2].tolist()
                fn = f0 + f1 + f2 + f3  # pyramidal cone, condim 3
                t1 = (f0 - f1) * mu1
                t2 = (f2 - f3) * mu2
                nx, ny, nz, ax, ay, az, bx, by, bz = frames[c].tolist()
                px, py, pz = con.pos[c].tolist()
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
        return acc, trunk

    def _feet(self, data: mujoco.MjData, acc: list[list[float]], out: TruthBatch, k: int) -> None:
        """Row k's per-foot contact point, normal, force, cone usage and contact-point slip speed."""
        fn_row = out.normal_force[k]
        inc = out.in_contact[k]
        usage_row = out.cone_usage[k]
        speed_row = out.slip_speed[k]
        sole_row = out.sole_speed[k]
        com = data.subtree_com[self.root_body].tolist()
        for i in range(4):
            s = acc[i]
            fn = s[0]
            fn_row[i] = fn
            out.force[k, i] = s[1:4]
            inc[i] = fn > CONTACT_N
            if fn <= 0.0:
                usage_row[i] = 0.0
                speed_row[i] = 0.0
                out.contact_p[k, i] = math.nan
                out.contact_n[k, i] = math.nan
                sole_row[i] = self._sole_speed(data, com, i)
                continue
            px, py, pz = s[4] / fn, s[5] / fn, s[6] / fn
            nx, ny, nz = s[7], s[8], s[9]
            nn = math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / nn, ny / nn, nz / nn
            fx, fy, fz = s[1], s[2], s[3]
            fdn = fx * nx + fy * ny + fz * nz
            ft = math.sqrt(max(0.0, fx * fx + fy * fy + fz * fz - fdn * fdn))
            usage_row[i] = ft / max(s[10], 1e-12)  # s[10] = mu * fn
            speed_row[i] = sole_row[i] = self._point_speed(data, com, i, px, py, pz, nx, ny, nz)
            self._last_normal[i] = (nx, ny, nz)
            out.contact_p[k, i] = (px, py, pz)
            out.contact_n[k, i] = (nx, ny, nz)

    def _point_speed(self, data: mujoco.MjData, com: list[float], i: int, px: float, py: float, pz: float,
                     nx: float, ny: float, nz: float) -> float:
        """Tangential speed (w.r.t. normal n) of foot i's material point at p: ``v + ω × (p - com)`` from
        ``cvel``, the body's spatial velocity about the subtree centre of mass (world axes)."""
        wx, wy, wz, vx, vy, vz = data.cvel[self._foot_bodies[i]].tolist()
        rx, ry, rz = px - com[0], py - com[1], pz - com[2]
        vx += wy * rz - wz * ry
        vy += wz * rx - wx * rz
        vz += wx * ry - wy * rx
        vdn = vx * nx + vy * ny + vz * nz
        return math.sqrt(max(0.0, vx * vx + vy * vy + vz * vz - vdn * vdn))

    def _sole_speed(self, data: mujoco.MjData, com: list[float], i: int) -> float:
        """Foot i off the ground: the speed of its material point that would touch, the sphere's lowest
        point along its latest contact normal. A sliding foot chatters (brief contact losses inside a
        stance); its slide goes on through them, and the stance's slide integral must see it."""
        nx, ny, nz = self._last_normal[i]
        r = self._foot_radius[i]
        cx, cy, cz = data.geom_xpos[self._foot_geom_ids[i]].tolist()
        return self._point_speed(data, com, i, cx - r * nx, cy - r * ny, cz - r * nz, nx, ny, nz)

    def _causal(self, out: TruthBatch, k: int, t: float) -> None:
        inc = out.in_contact[k]
        usage = out.cone_usage[k]
        speed = out.slip_speed[k]
        s0, c0 = self._stance_t0, self._cond_t0
        slip = out.slip[k]
        for i in range(4):
            if not inc[i]:
                s0[i] = math.nan
                c0[i] = math.nan
                slip[i] = False
                continue
            if math.isnan(s0[i]):
                s0[i] = t
            if usage[i] > CONE_USAGE or speed[i] > SLIP_SPEED_MPS:
                if math.isnan(c0[i]):
                    c0[i] = t
                slip[i] = (t - s0[i] >= STANCE_EDGE_S - 1e-9) and (t - c0[i] >= SLIP_MIN_S - 1e-9)
            else:
                c0[i] = math.nan
                slip[i] = False


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a 1-D boolean array."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


def label_slips(
    t: np.ndarray,
    in_contact: np.ndarray,
    cone_usage: np.ndarray,
    slip_speed: np.ndarray,
    min_s: float = SLIP_MIN_S,
    edge_s: float = STANCE_EDGE_S,
) -> np.ndarray:
    """Reference slip labels (N, 4) over a whole run (module docstring)."""
    n = t.shape[0]
    out = np.zeros((n, 4), dtype=bool)
    if n == 0:
        return out
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    cond = in_contact & ((cone_usage > CONE_USAGE) | (slip_speed > SLIP_SPEED_MPS))
    for i in range(4):
        for a, b in _runs(in_contact[:, i]):
            valid = (t[a:b] >= t[a] + edge_s - 1e-9) & (t[a:b] <= t[b - 1] - edge_s + 1e-9)
            seg = cond[a:b, i] & valid
            for c, d in _runs(seg):
                if t[a + d - 1] - t[a + c] + dt >= min_s - 1e-9:
                    out[a + c:a + d, i] = True
    return out


def slip_events(slip: np.ndarray) -> np.ndarray:
    """Onsets (rising edges) of the labels (N, 4) -> bool (N, 4)."""
    prev = np.vstack([np.zeros((1, slip.shape[1]), dtype=bool), slip[:-1]])
    return slip & ~prev


# ---- stances and slip events (module docstring) -----------------------------------------------------


@dataclass(frozen=True)
class Stances:
    """The stances of a run, each array (K,), sorted by start time then foot."""

    foot: npt.NDArray[np.int64]
    t_start_s: npt.NDArray[np.float64]
    t_end_s: npt.NDArray[np.float64]
    """Time of the stance's first and last sample in contact (s)."""
    slide_m: npt.NDArray[np.float64]
    """Time integral of the contact material point's tangential speed over the stance (m)."""

    def __len__(self) -> int:
        return int(self.foot.size)

    @property
    def is_slip(self) -> npt.NDArray[np.bool_]:
        """Which stances are slip events (slide above :data:`SLIP_SLIDE_M`)."""
        return self.slide_m > SLIP_SLIDE_M

    def slips(self) -> Stances:
        """Only the slip events."""
        keep = self.is_slip
        return Stances(self.foot[keep], self.t_start_s[keep], self.t_end_s[keep], self.slide_m[keep])

    def as_arrays(self) -> dict[str, np.ndarray]:
        """The stance table as the truth file stores it (:data:`STANCE_FIELDS`)."""
        return dict(zip(STANCE_FIELDS, (self.foot, self.t_start_s, self.t_end_s, self.slide_m), strict=True))

    @staticmethod
    def from_arrays(arrays: Mapping[str, np.ndarray]) -> Stances:
        """The stance table of a loaded truth file (KeyError naming a missing array)."""
        foot, t0, t1, slide = (np.asarray(arrays[k]) for k in STANCE_FIELDS)
        return Stances(foot.astype(np.int64), t0.astype(np.float64), t1.astype(np.float64),
                       slide.astype(np.float64))

    @staticmethod
    def from_rows(rows: Sequence[tuple[int, float, float, float]]) -> Stances:
        """Stances from ``(foot, t_start_s, t_end_s, slide_m)`` rows, in any order."""
        rows = sorted(rows, key=lambda r: (r[1], r[0]))
        cols = list(zip(*rows, strict=True)) if rows else [(), (), (), ()]
        return Stances(np.asarray(cols[0], np.int64), np.asarray(cols[1], np.float64),
                       np.asarray(cols[2], np.float64), np.asarray(cols[3], np.float64))


def bridge_gaps(t_s: np.ndarray, mask: np.ndarray, max_gap_s: float) -> np.ndarray:
    """``mask`` (N,) or (N, F) with every False run that lies between two True samples and lasts less
    than ``max_gap_s`` (from its first False sample to the next True one) set True."""
    m = np.array(mask, dtype=bool, copy=True)
    cols = m.reshape(m.shape[0], -1)
    for j in range(cols.shape[1]):
        for a, b in _runs(~cols[:, j]):
            if a > 0 and b < cols.shape[0] and t_s[b] - t_s[a] < max_gap_s - 1e-9:
                cols[a:b, j] = True
    return cols.reshape(m.shape)


def truth_stances(t_s: np.ndarray, in_contact: np.ndarray, sole_speed_mps: np.ndarray,
                  gap_s: float = STANCE_GAP_S) -> Stances:
    """The stances of a run and their slides (module docstring), from the truth's per-sample arrays:
    times (N,), contact flags (N, F) and the feet's material-point tangential speeds (N, F;
    ``TruthBatch.sole_speed``)."""
    t = np.asarray(t_s, dtype=np.float64)
    contact = np.asarray(in_contact, dtype=bool)
    speed = np.asarray(sole_speed_mps, dtype=np.float64)
    if t.ndim != 1 or contact.shape != speed.shape or contact.shape[:1] != t.shape:
        raise ValueError(f"truth_stances needs t (N,) and in_contact, slip_speed (N, F) of the same shape, got "
                         f"{t.shape}, {contact.shape}, {speed.shape}")
    if t.size == 0:
        return Stances.from_rows([])
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    stance = bridge_gaps(t, contact, gap_s)
    rows: list[tuple[int, float, float, float]] = []
    for foot in range(contact.shape[1]):
        for a, b in _runs(stance[:, foot]):
            rows.append((foot, float(t[a]), float(t[b - 1]), float(speed[a:b, foot].sum() * dt)))
    return Stances.from_rows(rows)


def save_truth(path: Path | str, batches: Sequence[TruthBatch]) -> None:
    """All batches into one compressed .npz: the fields of TruthBatch (``slip`` = reference labels,
    ``slip_causal`` = the streaming ones) and the stance table (:data:`STANCE_FIELDS`)."""
    b = concat(batches)
    arrays = {f.name: getattr(b, f.name) for f in fields(TruthBatch)}
    arrays["slip_causal"] = arrays.pop("slip")
    arrays["slip"] = label_slips(b.t, b.in_contact, b.cone_usage, b.slip_speed)
    arrays.update(truth_stances(b.t, b.in_contact, b.sole_speed).as_arrays())
    np.savez_compressed(Path(path), **arrays)

