"""Gravito-inertial stability margins GIIM / GIAM (paper eq. 6-8) and the support-point policies.

The stability polyhedron has one face per edge of the support polygon, through the CoM ``p_g``. For a
counter-clockwise edge a→b (seen from the CoM's side of the support), ``n_ab = (p_g - p_a) × (p_g - p_b)``
points outward, and::

    GIIM = min_faces acos(n·a / (|n||a|)) - π/2        (rad)
    GIAM = min_faces -(n·a) / |n|                      (m/s²)

with ``a = a_GIA = g_vec - a_com``. Both are positive while the GIA points inside the polyhedron, and
``GIAM = |a|·sin(GIIM)`` face by face (hence also for the minima).

"Seen from above" is taken as seen from the CoM, along the direction from the support's centroid to
the CoM: for a planar support any such parallel projection keeps the hull and its order (it is the same
as seen along +z on any walkable ground), and it makes the margins invariant under any rigid motion of
points, CoM and GIA together (a pure +z view flips the edge order when the scene is turned over).
With two support points, or collinear ones, the polyhedron collapses to the plane through the CoM and
that line and the margins become signed, never positive: ``GIAM = -|n̂·a|``, ``GIIM = -|asin(n̂·â)|``.
Fewer than two points give ``(-inf, -inf)``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Vec = tuple[float, float, float]

_REL_TOL = 1e-9
"""Relative tolerance (to the support's size) below which points count as collinear or coincident."""


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of (..., 3) arrays (np.cross has ~20 µs of overhead per call)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _hull_ccw(pts: list[tuple[float, float]]) -> list[int]:
    """Indices of the 2-D convex hull, counter-clockwise, collinear points dropped (monotone chain)."""
    order = sorted(range(len(pts)), key=lambda i: pts[i])
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    scale = max(max(xs) - min(xs), max(ys) - min(ys)) if pts else 0.0
    tol = (_REL_TOL * scale) ** 2

    def cross(o: int, a: int, b: int) -> float:
        (ox, oy), (ax, ay), (bx, by) = pts[o], pts[a], pts[b]
        return float((ax - ox) * (by - oy) - (ay - oy) * (bx - ox))

    lower: list[int] = []
    for i in order:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], i) <= tol:
            lower.pop()
        lower.append(i)
    upper: list[int] = []
    for i in reversed(order):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], i) <= tol:
            upper.pop()
        upper.append(i)
    return lower[:-1] + upper[:-1]


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cross_t(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _plane_margins(p_a: Vec, p_b: Vec, com: Vec, a_gia: Vec) -> tuple[float, float]:
    """Signed margins of the degenerate polyhedron: the plane through the CoM and the line a-b."""
    n = _cross_t(_sub(com, p_a), _sub(com, p_b))
    n_norm = math.sqrt(_dot(n, n))
    a_norm = math.sqrt(_dot(a_gia, a_gia))
    if n_norm == 0.0 or a_norm == 0.0:
        return -math.inf, -math.inf
    n_dot_a = _dot(n, a_gia)
    giam = -abs(n_dot_a / n_norm)
    giim = -abs(math.asin(max(-1.0, min(1.0, n_dot_a / (n_norm * a_norm)))))
    return giim, giam


def gia_margins(
    support_points_w: npt.ArrayLike, com_w: npt.ArrayLike, a_gia_w: npt.ArrayLike
) -> tuple[float, float]:
    """``(giim_rad, giam_mps2)`` of a support (k, 3), CoM (3,) and GIA (3,), all in one frame.

    Plain-float arithmetic: supports have a handful of points, where numpy's per-call overhead would
    dominate (this runs at 20 Hz per scout, and in batch over recorded logs).
    """
    raw = np.asarray(support_points_w, dtype=np.float64).reshape(-1, 3).tolist()
    pts: list[Vec] = [(p[0], p[1], p[2]) for p in raw]
    c_l = np.asarray(com_w, dtype=np.float64).reshape(3).tolist()
    a_l = np.asarray(a_gia_w, dtype=np.float64).reshape(3).tolist()
    com: Vec = (c_l[0], c_l[1], c_l[2])
    a: Vec = (a_l[0], a_l[1], a_l[2])
    k = len(pts)
    if k < 2:
        return -math.inf, -math.inf
    centroid: Vec = (sum(p[0] for p in pts) / k, sum(p[1] for p in pts) / k, sum(p[2] for p in pts) / k)
    rel = [_sub(p, centroid) for p in pts]
    sizes = [_dot(r, r) for r in rel]
    far = max(range(k), key=sizes.__getitem__)
    if sizes[far] == 0.0:
        return -math.inf, -math.inf  # all points coincide
    # View direction u: from the support towards the CoM (rotates with the scene; +z if degenerate).
    u = _sub(com, centroid)
    u_norm = math.sqrt(_dot(u, u))
    u = (0.0, 0.0, 1.0) if u_norm == 0.0 else (u[0] / u_norm, u[1] / u_norm, u[2] / u_norm)
    r0 = rel[far]
    e1 = _sub(r0, tuple(_dot(r0, u) * c for c in u))  # type: ignore[arg-type]
    e1_norm = math.sqrt(_dot(e1, e1))
    if e1_norm == 0.0:  # the support lies along u: a vertical line under the CoM
        return _plane_margins(pts[far], centroid, com, a)
    e1 = (e1[0] / e1_norm, e1[1] / e1_norm, e1[2] / e1_norm)
    e2 = _cross_t(u, e1)  # (e1, e2, u) right-handed: CCW in (e1, e2) = CCW seen from the CoM side
    xy = [(_dot(r, e1), _dot(r, e2)) for r in rel]
    hull = _hull_ccw(xy)
    if len(hull) < 3:  # two points or collinear: the extreme points along the line
        lo = min(range(k), key=lambda i: xy[i][0])
        hi = max(range(k), key=lambda i: xy[i][0])
        return _plane_margins(pts[lo], pts[hi], com, a)
    a_norm = math.sqrt(_dot(a, a))
    giam = math.inf
    cos_max = -math.inf
    for i, ia in enumerate(hull):
        ib = hull[(i + 1) % len(hull)]
        n = _cross_t(_sub(com, pts[ia]), _sub(com, pts[ib]))
        n_norm = math.sqrt(_dot(n, n))
        n_dot_a = _dot(n, a)
        giam = min(giam, -n_dot_a / n_norm)
        if a_norm > 0.0:
            cos_max = max(cos_max, n_dot_a / (n_norm * a_norm))
    if a_norm == 0.0:
        return -math.inf, giam
    # min over faces of acos(cos) is acos of the largest cosine
    giim = math.acos(max(-1.0, min(1.0, cos_max))) - math.pi / 2
    return giim, giam


def gia_vector(gravity_mps2: float, a_com_w: npt.ArrayLike) -> FloatArray:
    """``a_GIA = g_vec - a_com`` with ``g_vec = (0, 0, -g)`` in the mission frame."""
    return np.array([0.0, 0.0, -float(gravity_mps2)]) - np.asarray(a_com_w, dtype=np.float64)


class SupportTracker:
    """Which contact points support the robot at a sample time, under the mission's GIA policy.

    ``stance``: the feet in contact at that frame. ``stride``: the latest contact point of each foot
    within the last ``window_s`` (a gait cycle), so a trot's diagonal pairs together make the
    quasi-static support of the stride. State (each foot's latest contact point and time) carries across
    batches.
    """

    def __init__(self, policy: str) -> None:
        if policy not in ("stride", "stance"):
            raise ValueError(f"unknown GIA support policy {policy!r}")
        self.policy = policy
        self.last_t_s = np.full(4, -math.inf)
        self.last_p_w = np.zeros((4, 3))

    def supports(
        self,
        t_s: FloatArray,
        contact: npt.NDArray[np.bool_],
        contact_p_w: FloatArray,
        sample_idx: npt.NDArray[np.intp],
        window_s: float,
    ) -> list[FloatArray]:
        """Support points (k, 3) at each frame of ``sample_idx``; consumes the whole batch's contacts.

        ``t_s`` (N,), ``contact`` (N, 4) bool, ``contact_p_w`` (N, 4, 3) contact points in the mission
        frame. The tracker's state advances to the batch's end.
        """
        n = len(t_s)
        idx = np.where(contact, np.arange(n)[:, None], -1)
        last = np.maximum.accumulate(idx, axis=0)  # (N, 4): latest contact frame at or before each frame
        out: list[FloatArray] = []
        feet = np.arange(4)
        for i in sample_idx:
            li = last[i]
            have = li >= 0
            lt = np.where(have, t_s[np.maximum(li, 0)], self.last_t_s)
            lp = np.where(have[:, None], contact_p_w[np.maximum(li, 0), feet], self.last_p_w)
            use = contact[i] if self.policy == "stance" else lt >= t_s[i] - window_s
            out.append(lp[use])
        final = last[-1]
        have = final >= 0
        self.last_t_s = np.where(have, t_s[np.maximum(final, 0)], self.last_t_s)
        self.last_p_w = np.where(have[:, None], contact_p_w[np.maximum(final, 0), feet], self.last_p_w)
        return out
