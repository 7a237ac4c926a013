"""Ground truth of a simulated scout: true base pose, true contact points, slip labels.

Read after ``mj_step2`` (or ``mj_step``): then the contact list, the constraint forces and ``cvel``
describe the same (pre-integration) state. ``mj_contactForce`` gives the force in the contact frame
(normal from geom1 to geom2); the force on the foot is flipped when the foot is geom1.

Slip (notes/estimators.md §1): a foot slips when it is in contact (normal force > 1 N) and either uses
more than 95 % of its friction cone or its **contact point** moves tangentially faster than 5 cm/s, for
at least 20 ms; the first and last 20 ms of a stance are ignored.

- ``TruthBatch.slip`` is the causal label (known at that sample: the condition has held for 20 ms and
  the stance is at least 20 ms old; it cannot know whether the stance ends within 20 ms);
- ``label_slips`` is the reference label over a whole run (backdates each slip to its onset and drops
  the last 20 ms of each stance); ``save_truth`` stores both (``slip_causal``, ``slip``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import mujoco
import numpy as np

from sim_fleet.robot import RobotInfo

CONTACT_N = 1.0  # N, normal force above which a foot is in contact (ground truth)
CONE_USAGE = 0.95  # share of the friction cone that counts as slipping
SLIP_SPEED_MPS = 0.05  # contact-point tangential speed that counts as slipping
SLIP_MIN_S = 0.02  # the condition must hold this long
STANCE_EDGE_S = 0.02  # ignored at both ends of a stance
_FEET_IDX = np.arange(4)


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

    def __init__(self, model: mujoco.MjModel, info: RobotInfo) -> None:
        self.model = model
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
        self._stance_t0 = [math.nan] * 4  # s, start of the current stance
        self._cond_t0 = [math.nan] * 4  # s, start of the current slip condition

    def measure(self, data: mujoco.MjData, out: TruthBatch, k: int, t: float) -> None:
        """Fill the contact fields of row k of ``out`` from ``data`` (after mj_step2; t: the state's
        time, i.e. ``data.time`` before the step advanced it)."""
        out.t[k] = t
        ncon = data.ncon
        fn = out.normal_force[k]
        fn[:] = 0.0
        inc = out.in_contact[k]
        inc[:] = False
        out.trunk_contact[k] = False
        if ncon:
            con = data.contact
            geoms = con.geom[:ncon]
            out.trunk_contact[k] = bool(self.is_trunk[geoms].any())
            f1 = self.foot_of_geom[geoms[:, 0]]
            f2 = self.foot_of_geom[geoms[:, 1]]
            idx = np.nonzero(((f1 >= 0) | (f2 >= 0)) & (con.efc_address[:ncon] >= 0))[0]
            if idx.size:
                self._measure_feet(data, out, k, con, idx, f1[idx], f2[idx])
        self._causal(out, k, t)

    def _measure_feet(self, data: mujoco.MjData, out: TruthBatch, k: int, con: object,
                      idx: np.ndarray, f1: np.ndarray, f2: np.ndarray) -> None:
        # pyramidal cone, condim 3 (the foot geoms' condim): 4 edge forces per contact
        adr = con.efc_address[idx]  # type: ignore[attr-defined]
        pyr = data.efc_force[adr[:, None] + np.arange(4)]
        fric = con.friction[idx]  # type: ignore[attr-defined]
        fc = np.empty((idx.size, 3))
        fc[:, 0] = pyr.sum(axis=1)
        fc[:, 1] = (pyr[:, 0] - pyr[:, 1]) * fric[:, 0]
        fc[:, 2] = (pyr[:, 2] - pyr[:, 3]) * fric[:, 1]
        frame = con.frame[idx].reshape(-1, 3, 3)  # type: ignore[attr-defined]
        on2 = f2 >= 0
        sign = np.where(on2, 1.0, -1.0)  # foot is geom2: force on it is +, geom1: -
        foot = np.where(on2, f2, f1)
        onehot = (foot[None, :] == _FEET_IDX[:, None]).astype(float)  # (4, k)
        w = fc[:, 0]
        ow = onehot * w[None, :]
        fn = ow.sum(axis=1)  # (4,)
        f_world = (frame * fc[:, :, None]).sum(axis=1) * sign[:, None]  # (k, 3)
        force = onehot @ f_world
        has = fn > 0.0
        safe = np.where(has, fn, 1.0)
        p = (ow @ con.pos[idx]) / safe[:, None]  # type: ignore[attr-defined]
        n = ow @ (frame[:, 0, :] * sign[:, None])
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
        mu = (ow @ fric[:, 0]) / safe
        f_t = force - (force * n).sum(axis=1)[:, None] * n
        usage = np.linalg.norm(f_t, axis=1) / np.maximum(mu * safe, 1e-12)
        cv = data.cvel[self.info.foot_bodies]  # [ang, lin] about the root subtree CoM
        r = p - data.subtree_com[self.root_body]
        ang = cv[:, 0:3]
        v = cv[:, 3:6] + np.column_stack((ang[:, 1] * r[:, 2] - ang[:, 2] * r[:, 1],
                                          ang[:, 2] * r[:, 0] - ang[:, 0] * r[:, 2],
                                          ang[:, 0] * r[:, 1] - ang[:, 1] * r[:, 0]))
        v_t = v - (v * n).sum(axis=1)[:, None] * n
        speed = np.linalg.norm(v_t, axis=1)
        out.normal_force[k] = fn
        out.force[k] = force
        out.cone_usage[k] = np.where(has, usage, 0.0)
        out.slip_speed[k] = np.where(has, speed, 0.0)
        nan = np.nan
        out.contact_p[k] = np.where(has[:, None], p, nan)
        out.contact_n[k] = np.where(has[:, None], n, nan)
        out.in_contact[k] = fn > CONTACT_N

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


def save_truth(path: Path | str, batches: Sequence[TruthBatch]) -> None:
    """All batches into one compressed .npz (fields of TruthBatch; ``slip`` = reference labels,
    ``slip_causal`` = the streaming ones)."""
    b = concat(batches)
    arrays = {f.name: getattr(b, f.name) for f in fields(TruthBatch)}
    arrays["slip_causal"] = arrays.pop("slip")
    arrays["slip"] = label_slips(b.t, b.in_contact, b.cone_usage, b.slip_speed)
    np.savez_compressed(Path(path), **arrays)


def load_truth(path: Path | str) -> dict[str, np.ndarray]:
    with np.load(Path(path)) as z:
        return {k: z[k] for k in z.files}
