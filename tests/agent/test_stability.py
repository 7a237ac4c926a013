"""GIA margins: the closed-form case, the identity GIAM = |a|·sin(GIIM), invariances, degenerate supports."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agent.estimators.stability import SupportTracker, gia_margins, gia_vector
from agent.kinematics import RobotModel

LUNAR_G = 1.62
BOX = np.array([[0.2, 0.15, 0.0], [-0.2, 0.15, 0.0], [0.2, -0.15, 0.0], [-0.2, -0.15, 0.0]])
COM = np.array([0.0, 0.0, 0.3])


def test_closed_form_rectangle() -> None:
    giim, giam = gia_margins(BOX, COM, gia_vector(LUNAR_G, np.zeros(3)))
    assert giim == pytest.approx(math.atan(0.15 / 0.3), abs=1e-9)
    assert giim == pytest.approx(0.463648, abs=1e-6)
    assert giam == pytest.approx(0.724486, abs=1e-6)
    assert giam == pytest.approx(LUNAR_G * math.sin(giim), abs=1e-12)


def test_interior_points_drop_out() -> None:
    pts = np.vstack([BOX, [[0.05, 0.0, 0.0], [0.0, 0.1, 0.0], [0.2, 0.0, 0.0]]])  # inside / on an edge
    a = gia_vector(LUNAR_G, [0.1, 0.2, 0.0])
    assert gia_margins(pts, COM, a) == pytest.approx(gia_margins(BOX, COM, a), abs=1e-12)


def test_gia_outside_gives_negative_margins() -> None:
    giim, giam = gia_margins(BOX, COM, [0.0, 2.0, -1.62])  # pushed hard sideways: tips over
    assert giim < 0 and giam < 0


def _plane_normal(a: np.ndarray, b: np.ndarray, com: np.ndarray) -> np.ndarray:
    n = np.cross(com - a, com - b)
    return n / np.linalg.norm(n)


def test_two_points_signed() -> None:
    a, b = np.array([0.2, 0.1, 0.0]), np.array([-0.2, -0.1, 0.0])
    acc = np.array([0.1, -0.05, -1.62])
    n = _plane_normal(a, b, COM)
    giim, giam = gia_margins(np.array([a, b]), COM, acc)
    assert giam == pytest.approx(-abs(n @ acc), abs=1e-12)
    assert giim == pytest.approx(-abs(math.asin(n @ acc / np.linalg.norm(acc))), abs=1e-12)
    assert giim < 0 and giam < 0
    # GIA inside the plane: both margins zero
    in_plane = np.cross(n, b - a)
    giim0, giam0 = gia_margins(np.array([a, b]), COM, -in_plane * 3.0)
    assert giim0 == pytest.approx(0.0, abs=1e-12) and giam0 == pytest.approx(0.0, abs=1e-12)


def test_collinear_points_are_the_two_point_case() -> None:
    a, b = np.array([0.2, 0.1, 0.0]), np.array([-0.2, -0.1, 0.0])
    acc = np.array([0.1, -0.05, -1.62])
    pts = np.array([a, 0.5 * (a + b), b, 0.25 * a + 0.75 * b])
    assert gia_margins(pts, COM, acc) == pytest.approx(gia_margins(np.array([a, b]), COM, acc), abs=1e-12)


def test_fewer_than_two_points() -> None:
    acc = gia_vector(LUNAR_G, np.zeros(3))
    assert gia_margins(np.empty((0, 3)), COM, acc) == (-math.inf, -math.inf)
    assert gia_margins(BOX[:1], COM, acc) == (-math.inf, -math.inf)
    assert gia_margins(np.array([BOX[0], BOX[0]]), COM, acc) == (-math.inf, -math.inf)


def test_laikago_standing_figures() -> None:
    robot = RobotModel.load("laikago")
    feet = robot.foot_positions_base(robot.q_nominal_rad)
    feet[:, 2] -= robot.foot_radius_m
    com = robot.com_base(robot.q_nominal_rad)
    giim, giam = gia_margins(feet, com, [0.0, 0.0, -LUNAR_G])
    assert giim == pytest.approx(0.311, abs=2e-3)
    assert giam == pytest.approx(0.496, abs=2e-3)
    assert gia_margins(feet, com, [0.0, 0.0, -9.81])[1] == pytest.approx(3.006, abs=5e-3)
    th = math.radians(20.0)
    facing_up = np.array([-math.sin(th), 0.0, -math.cos(th)]) * LUNAR_G  # gravity in the base frame
    assert gia_margins(feet, com, facing_up) == pytest.approx((0.186, 0.300), abs=3e-3)
    across = np.array([0.0, math.sin(th), -math.cos(th)]) * LUNAR_G
    assert gia_margins(feet, com, across)[0] == pytest.approx(-0.038, abs=3e-3)


# ---- property tests -------------------------------------------------------------------------------

coord = st.floats(-0.4, 0.4, allow_nan=False)
support = st.lists(st.tuples(coord, coord, st.floats(-0.05, 0.05)), min_size=3, max_size=7)
gia = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-12.0, -0.5))
com_st = st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(0.2, 0.6))
quat = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 0.1)


def _area(pts: np.ndarray) -> float:
    """Twice the largest triangle area of the xy points (a cheap non-degeneracy measure)."""
    best = 0.0
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            for k in range(j + 1, len(pts)):
                u, v = pts[j, :2] - pts[i, :2], pts[k, :2] - pts[i, :2]
                best = max(best, abs(u[0] * v[1] - u[1] * v[0]))
    return best


def _rot(q: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = np.array(q) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@settings(max_examples=200, deadline=None)
@given(support, com_st, gia)
def test_giam_equals_norm_times_sin_giim(pts_l: list, com_t: tuple, a_t: tuple) -> None:
    pts = np.array(pts_l)
    assume(_area(pts) > 1e-3)
    a = np.array(a_t)
    giim, giam = gia_margins(pts, np.array(com_t), a)
    assert giam == pytest.approx(np.linalg.norm(a) * math.sin(giim), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(support, com_st, gia, st.randoms(use_true_random=False), st.tuples(coord, coord, coord),
       st.floats(-math.pi, math.pi), quat)
def test_margins_invariant_to_order_translation_rotation(
    pts_l: list, com_t: tuple, a_t: tuple, rnd, shift_t: tuple, yaw: float, q: tuple
) -> None:
    pts, com, a = np.array(pts_l), np.array(com_t), np.array(a_t)
    assume(_area(pts) > 1e-3)
    want = gia_margins(pts, com, a)
    perm = list(range(len(pts)))
    rnd.shuffle(perm)
    assert gia_margins(pts[perm], com, a) == pytest.approx(want, abs=1e-9)
    shift = np.array(shift_t) * 10.0
    assert gia_margins(pts + shift, com + shift, a) == pytest.approx(want, abs=1e-9)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert gia_margins(pts @ rz.T, rz @ com, rz @ a) == pytest.approx(want, abs=1e-9)
    r3 = _rot(q)  # a full 3-D rotation of points, CoM and GIA together
    assert gia_margins(pts @ r3.T + shift, r3 @ com + shift, r3 @ a) == pytest.approx(want, abs=1e-9)


# ---- support policies -----------------------------------------------------------------------------

def test_support_policies() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3])
    contact = np.array([[1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0], [0, 1, 1, 0]], bool)
    pts = np.arange(4 * 4 * 3, dtype=float).reshape(4, 4, 3)
    stance = SupportTracker("stance").supports(t, contact, pts, np.array([1, 3]), window_s=0.7)
    np.testing.assert_array_equal(stance[0], pts[1, [0, 3]])
    np.testing.assert_array_equal(stance[1], pts[3, [1, 2]])
    tracker = SupportTracker("stride")
    stride = tracker.supports(t, contact, pts, np.array([1, 3]), window_s=0.7)
    np.testing.assert_array_equal(stride[0], pts[1, [0, 3]])  # FR, RL not seen yet
    np.testing.assert_array_equal(stride[1], [pts[1, 0], pts[3, 1], pts[3, 2], pts[1, 3]])  # latest of each
    # next batch: all in swing; the last contacts age out of the window
    later = tracker.supports(np.array([0.5, 0.95]), np.zeros((2, 4), bool), pts[:2], np.array([0, 1]), 0.7)
    assert len(later[0]) == 4 and len(later[1]) == 2
    with pytest.raises(ValueError):
        SupportTracker("both")
