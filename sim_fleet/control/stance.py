"""Stance forces: a single-rigid-body QP (OSQP, fixed sparsity: one ``update`` + ``solve`` per tick).

Variables: the four feet's contact forces f (12, world frame, force exerted by the ground on the foot).

    minimise   ‖A f - b‖²_S + α‖f‖² + β‖f - f_prev‖²
    subject to f_min ≤ n·f ≤ f_max            (stance feet; 0 ≤ n·f ≤ 0 for swing feet)
               |t_1·f| + |t_2·f| ≤ μ n·f       (friction pyramid in the terrain frame)

with A = [I I I I; [r_1]× … [r_4]×] (r_i from the CoM to contact i) and b the desired wrench about the
CoM (world frame).

The pyramid is the one *inscribed* in the cone (faces ±t_1 ± t_2): the force a pyramid foot can take,
as MuJoCo's pyramidal cone (edges n ± μ t_k) bounds it, and inside any round cone of the same μ. The
box |t_k·f| ≤ μ n·f of the first version let the QP ask for μ along the slope *and* μ across it, √2 μ
together: on ``ramp:20`` (μ 0.45 under the feet, tan 20° = 0.36 needed against gravity alone) it asked
for a lateral share next to a near-μ uphill share that no foot could take, the feet slid, the onboard
estimate (whose legs see a sliding foot as body motion) lagged the slide, and three of four 20° runs
fell (docs/simulation.md "Stance forces").
"""

from __future__ import annotations

import warnings

import numpy as np
import osqp
import scipy.sparse as sp

_ROWS_PER_FOOT = 5  # normal bound + 4 pyramid faces
WRENCH_WEIGHTS = (1.0, 1.0, 1.0, 10.0, 10.0, 10.0)
"""Weights S of the force (N) and torque (N·m) rows: the attitude is held tighter than the position."""
FORCE_REG = 1e-4
"""α: 12 forces for 6 wrench rows leave a null space; a small ‖f‖² term makes the QP strictly convex."""
FORCE_SMOOTHING = 1e-3
"""β: pull toward the previous tick's forces, so the solution does not jump between equivalent splits."""
OSQP_SETTINGS = {"warm_starting": True, "polishing": False, "eps_abs": 1e-4, "eps_rel": 1e-4,
                 "max_iter": 200, "adaptive_rho": True, "check_termination": 10}
"""One solve per control tick: warm-started from the previous one, loose tolerances, bounded work."""


class BalanceQP:
    """Stance-force allocation; ``solve`` returns forces (4, 3) in the world frame."""

    def __init__(
        self,
        mu: float = 0.5,
        f_min: float = 1.0,
        f_max: float = 150.0,
        wrench_weights: tuple[float, ...] = WRENCH_WEIGHTS,
        alpha: float = FORCE_REG,
        beta: float = FORCE_SMOOTHING,
    ) -> None:
        self.mu = mu
        self.f_min = f_min
        self.f_max = f_max
        self.s = np.asarray(wrench_weights, dtype=float)
        self.alpha = alpha
        self.beta = beta
        self.f_prev = np.zeros(12)
        self._a = np.zeros((6, 12))
        for i in range(4):
            self._a[0:3, 3 * i:3 * i + 3] = np.eye(3)
        # upper triangle of the dense 12x12 P, in CSC order (column by column)
        iu_cols, iu_rows = [], []
        for c in range(12):
            for r in range(c + 1):
                iu_rows.append(r)
                iu_cols.append(c)
        self._p_rows = np.array(iu_rows)
        self._p_cols = np.array(iu_cols)
        self._p_flat = self._p_rows * 12 + self._p_cols  # the same entries of the C-ordered 12x12 P, flat
        self._p_diag = np.flatnonzero(self._p_rows == self._p_cols)  # where P's diagonal lies in them
        self._reg = self.alpha + self.beta
        # the [r]x blocks of A as one scatter: A.flat[dst] = r.flat[src] * sign (a sign flip is exact)
        dst, src, sign = [], [], []
        for row, col_off, r_col, sgn in ((3, 1, 2, -1.0), (3, 2, 1, 1.0), (4, 0, 2, 1.0), (4, 2, 0, -1.0),
                                         (5, 0, 1, -1.0), (5, 1, 0, 1.0)):
            for i in range(4):
                dst.append(row * 12 + 3 * i + col_off)
                src.append(3 * i + r_col)
                sign.append(sgn)
        self._cross_dst, self._cross_src, self._cross_sign = np.array(dst), np.array(src), np.array(sign)
        self._s_col = self.s[:, None]
        self._masks: dict[tuple[bool, ...], np.ndarray] = {}
        """The (12,) 0/1 force mask of each stance pattern seen (16 at most), made once."""
        p0 = sp.csc_matrix(np.triu(np.ones((12, 12))))
        # constraint matrix: 20 rows, each row has the 3 columns of its foot
        c_mat = np.zeros((4 * _ROWS_PER_FOOT, 12))
        for i in range(4):
            c_mat[_ROWS_PER_FOOT * i:_ROWS_PER_FOOT * (i + 1), 3 * i:3 * i + 3] = 1.0
        a0 = sp.csc_matrix(c_mat)
        # CSC order of A's values: column by column, rows ascending (5 rows of one foot per column)
        self._ax_rows = np.array([r for c in range(12) for r in range(20)
                                  if c_mat[r, c] != 0.0])
        self._ax_cols = np.array([c for c in range(12) for r in range(20) if c_mat[r, c] != 0.0])
        self._l = np.zeros(20)
        self._u = np.zeros(20)
        self._rows = np.zeros((20, 12))  # dense constraint values (only the foot blocks are used)
        self._prob = osqp.OSQP()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._prob.setup(p0, np.zeros(12), a0, -np.ones(20), np.ones(20), verbose=False, **OSQP_SETTINGS)
        self._solver = self._prob._solver  # direct calls: the wrapper's bookkeeping costs ~20 µs
        self._normal = np.array([np.nan, np.nan, np.nan])
        self._stance_key: tuple[bool, ...] | None = None

    def _set_friction(self, normal: np.ndarray) -> None:
        n = normal / np.linalg.norm(normal)
        t1 = np.array([n[2], 0.0, -n[0]])  # (0, 1, 0) x n
        t1 /= np.linalg.norm(t1)
        t2 = np.array([n[1] * t1[2] - n[2] * t1[1], n[2] * t1[0] - n[0] * t1[2],
                       n[0] * t1[1] - n[1] * t1[0]])
        mu = self.mu
        d1, d2 = t1 + t2, t1 - t2  # the inscribed pyramid's faces: |d_k·f| ≤ μ n·f
        block = np.array([n, d1 - mu * n, d1 + mu * n, d2 - mu * n, d2 + mu * n])
        for i in range(4):
            self._rows[_ROWS_PER_FOOT * i:_ROWS_PER_FOOT * (i + 1), 3 * i:3 * i + 3] = block
        self._solver.update_data_mat(P_x=None, P_i=None,
                                     A_x=self._rows[self._ax_rows, self._ax_cols].copy(), A_i=None)
        self._normal = normal.copy()

    def _set_bounds(self, stance: tuple[bool, ...]) -> None:
        inf = 1e30
        for i, on in enumerate(stance):
            k = _ROWS_PER_FOOT * i
            self._l[k] = self.f_min if on else 0.0
            self._u[k] = self.f_max if on else 0.0
            self._l[k + 1], self._u[k + 1] = -inf, 0.0
            self._l[k + 2], self._u[k + 2] = 0.0, inf
            self._l[k + 3], self._u[k + 3] = -inf, 0.0
            self._l[k + 4], self._u[k + 4] = 0.0, inf
        self._stance_key = stance

    def solve(
        self,
        r: np.ndarray,
        wrench: np.ndarray,
        stance: tuple[bool, ...],
        normal: np.ndarray,
    ) -> np.ndarray:
        """Forces (4, 3), world frame. r (4, 3): CoM -> contact points; wrench (6,) about the CoM."""
        dn = normal - self._normal
        if not float(dn @ dn) < 1e-6:  # re-tilt the pyramids when the normal moved by > ~0.06°
            self._set_friction(normal)
        a = self._a
        # [r]x blocks: a[3, 1::3] = -r[:, 2], a[3, 2::3] = r[:, 1], a[4, 0::3] = r[:, 2],
        # a[4, 2::3] = -r[:, 0], a[5, 0::3] = -r[:, 1], a[5, 1::3] = r[:, 0]
        a.ravel()[self._cross_dst] = r.ravel()[self._cross_src] * self._cross_sign
        sa = a * self._s_col
        p = a.T @ sa
        p_x = p.ravel().take(self._p_flat)  # P's upper triangle in CSC order
        p_x[self._p_diag] += self._reg
        q = -(sa.T @ wrench) - self.beta * self.f_prev
        mask = self._masks.get(stance)
        if mask is None:
            mask = self._masks[stance] = np.repeat(np.asarray(stance, dtype=float), 3)
        q *= mask  # swing feet: f = 0 anyway; keep their q at 0
        if stance != self._stance_key:
            self._set_bounds(stance)
            self._solver.update_data_vec(q=q, l=self._l, u=self._u)
        else:
            self._solver.update_data_vec(q=q, l=None, u=None)
        self._solver.update_data_mat(P_x=p_x, P_i=None, A_x=None, A_i=None)
        self._solver.solve()
        f = np.array(self._solver.solution.x)
        if not np.isfinite(f).all():
            f = self.f_prev.copy()
        f *= mask
        self.f_prev = f
        return f.reshape(4, 3)
