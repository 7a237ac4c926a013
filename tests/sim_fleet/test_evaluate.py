"""Scoring against ground truth: truth slip events, detection matching, precision / recall, elevation RMSE.

All on constructed arrays with known answers (no simulation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.grid import LocalGrid
from schemas.geometry import cell_center
from sim_fleet.evaluate import (
    EVENT_GAP_S,
    MATCH_TOLERANCE_S,
    STANCE_GAP_S,
    SlipEvents,
    bridge_gaps,
    elevation_score,
    match_slips,
    truth_slip_events,
)
from sim_fleet.terrains.base import Terrain

DT = 0.002


class Track:
    """Truth arrays of a run at 500 Hz, built piece by piece."""

    def __init__(self, duration_s: float) -> None:
        self.n = round(duration_s / DT)
        self.t = np.asarray(np.arange(self.n) * DT, np.float64)
        self.in_contact = np.zeros((self.n, 4), bool)
        self.cone = np.zeros((self.n, 4))
        self.speed = np.zeros((self.n, 4))
        self.p = np.full((self.n, 4, 3), np.nan)

    def idx(self, t0: float, t1: float) -> slice:
        return slice(round(t0 / DT), round(t1 / DT))

    def stance(self, foot: int, t0: float, t1: float) -> None:
        s = self.idx(t0, t1)
        self.in_contact[s, foot] = True
        self.p[s, foot] = (1.0, 2.0, 0.0)

    def gap(self, foot: int, t0: float, t1: float) -> None:
        s = self.idx(t0, t1)
        self.in_contact[s, foot] = False
        self.p[s, foot] = np.nan

    def slide(self, foot: int, t0: float, t1: float, dx_m: float = 0.0, cone: bool = False) -> None:
        """Slip condition on [t0, t1); the contact point moves by dx_m along x over it, and stays."""
        s = self.idx(t0, t1)
        if cone:
            self.cone[s, foot] = 1.0
        else:
            self.speed[s, foot] = 0.2
        k = s.stop - s.start
        self.p[s, foot, 0] += np.linspace(0.0, dx_m, k)
        self.p[s.stop:, foot, 0] += dx_m

    def events(self) -> SlipEvents:
        p = np.where(self.in_contact[..., None], self.p, np.nan)
        return truth_slip_events(self.t, self.in_contact, self.cone, self.speed, p)


# ---- bridge_gaps -----------------------------------------------------------------------------------


def test_bridge_gaps_fills_short_inner_gaps_only() -> None:
    t = np.asarray(np.arange(20) * 0.01, np.float64)
    m = np.zeros(20, bool)
    m[2:5] = m[7:9] = m[15:18] = True  # gaps: [5, 7) 20 ms, [9, 15) 60 ms; leading and trailing False
    out = bridge_gaps(t, m, 0.05)
    expect = m.copy()
    expect[5:7] = True
    np.testing.assert_array_equal(out, expect)
    np.testing.assert_array_equal(bridge_gaps(t, m, 0.07)[2:18], np.ones(16, bool))
    assert not bridge_gaps(t, m, 1.0)[:2].any() and not bridge_gaps(t, m, 1.0)[18:].any()
    two = bridge_gaps(t, np.stack([m, ~m], axis=1), 0.05)  # columns are independent
    np.testing.assert_array_equal(two[:, 0], expect)
    assert m is not out and not m[5:7].any()  # input left untouched


# ---- truth events ----------------------------------------------------------------------------------


def test_one_slide_through_contact_chatter_is_one_event() -> None:
    tr = Track(1.0)
    tr.stance(0, 0.1, 0.5)
    tr.slide(0, 0.2, 0.3, dx_m=0.05)
    for g in (0.22, 0.25, 0.28):  # the sliding foot bounces: 6 ms contact losses
        tr.gap(0, g, g + 0.006)
    ev = tr.events()
    assert len(ev) == 1
    assert ev.foot.tolist() == [0]
    assert ev.t_start_s[0] == pytest.approx(0.2) and ev.t_end_s[0] == pytest.approx(0.3 - DT)
    assert ev.disp_m[0] == pytest.approx(0.05, abs=2e-3)
    assert STANCE_GAP_S > 0.006


def test_slip_samples_merge_below_event_gap_and_split_above() -> None:
    tr = Track(1.5)
    tr.stance(1, 0.1, 1.4)
    tr.slide(1, 0.2, 0.23)
    tr.slide(1, 0.23 + 0.5 * EVENT_GAP_S, 0.3)  # a pause shorter than EVENT_GAP_S: same slip
    tr.slide(1, 0.3 + 2.0 * EVENT_GAP_S, 0.45, cone=True)  # a longer pause: a new slip (cone criterion)
    ev = tr.events()
    assert ev.foot.tolist() == [1, 1]
    assert ev.t_start_s.tolist() == pytest.approx([0.2, 0.3 + 2.0 * EVENT_GAP_S])


def test_stance_edges_short_conditions_and_separate_stances() -> None:
    tr = Track(2.0)
    tr.stance(2, 0.1, 0.6)
    tr.slide(2, 0.1, 0.118)  # entirely inside the first 20 ms of the stance
    tr.slide(2, 0.3, 0.316)  # only 16 ms of slip condition: not a slip
    tr.slide(2, 0.585, 0.6)  # inside the last 20 ms
    tr.stance(2, 0.9, 1.4)  # a new stance after a 300 ms swing: its own events
    tr.slide(2, 1.0, 1.05, dx_m=0.01)
    tr.stance(3, 0.9, 1.4)
    tr.slide(3, 1.0, 1.05, dx_m=0.03)
    ev = tr.events()
    assert ev.foot.tolist() == [2, 3]
    assert ev.t_start_s.tolist() == pytest.approx([1.0, 1.0])
    np.testing.assert_allclose(ev.disp_m, [0.01, 0.03], atol=1e-3)


def test_no_contact_no_events() -> None:
    tr = Track(0.5)
    tr.speed[:] = 1.0  # a swinging foot moves fast, but it is not in contact
    assert len(tr.events()) == 0
    assert len(truth_slip_events(np.empty(0), np.zeros((0, 4), bool), np.zeros((0, 4)), np.zeros((0, 4)),
                                 np.zeros((0, 4, 3)))) == 0


# ---- matching, precision, recall -------------------------------------------------------------------


EVENTS = SlipEvents(
    foot=np.array([0, 0, 1, 2]),
    t_start_s=np.array([1.0, 3.0, 1.0, 5.0]),
    t_end_s=np.array([1.2, 3.1, 1.1, 5.05]),
    disp_m=np.array([0.005, 0.015, 0.03, 0.05]),
)


def test_match_slips_precision_and_recall_by_size() -> None:
    tol = MATCH_TOLERANCE_S
    detections = [
        (1.1, 0),  # inside event 0
        (1.15, 0),  # a second onset in the same event: matches, catches nothing new
        (3.1 + 0.5 * tol, 0),  # just after event 1, within the tolerance
        (1.05, 3),  # right time, wrong foot: false
        (5.05 + 2.0 * tol, 2),  # too late for event 3: false
        (8.0, 1),  # nothing there: false
    ]
    s = match_slips(detections, EVENTS, "displacement", duration_s=120.0)
    assert (s.detected, s.matched_detections) == (6, 3)
    assert s.precision == pytest.approx(0.5)
    assert s.events == {0.0: 4, 0.01: 3, 0.02: 2}
    assert s.caught == {0.0: 2, 0.01: 1, 0.02: 0}
    assert s.recall() == pytest.approx(0.5)
    assert s.recall(0.01) == pytest.approx(1 / 3)
    assert s.recall(0.02) == 0.0
    assert s.false_per_min == pytest.approx(1.5)
    d = s.as_dict()
    assert d["recall_all"] == pytest.approx(0.5) and d["events_gt_2cm"] == 2 and d["caught_gt_1cm"] == 1
    assert d["detections_per_min"] == pytest.approx(3.0)


def test_match_slips_tolerance_before_the_start() -> None:
    tol = MATCH_TOLERANCE_S
    early = match_slips([(5.0 - 0.5 * tol, 2)], EVENTS, "paper", 60.0)
    assert early.matched_detections == 1 and early.caught[0.02] == 1
    too_early = match_slips([(5.0 - 1.5 * tol, 2)], EVENTS, "paper", 60.0)
    assert too_early.matched_detections == 0


def test_empty_cases_are_nan_not_errors() -> None:
    none = match_slips([], EVENTS, "paper", 60.0)
    assert math.isnan(none.precision) and none.recall() == 0.0 and none.false_per_min == 0.0
    clean = match_slips([(1.0, 0)], SlipEvents.from_rows([]), "displacement", 60.0)
    assert clean.precision == 0.0 and math.isnan(clean.recall()) and clean.false_per_min == pytest.approx(1.0)


# ---- elevation -------------------------------------------------------------------------------------


def _plane(a: float, b: float, c: float) -> Terrain:
    xs = -2.0 + 0.1 * np.arange(41)
    ys = -2.0 + 0.1 * np.arange(41)
    xx, yy = np.meshgrid(xs, ys)
    return Terrain(name="plane", heights_m=a * xx + b * yy + c, origin_xy_m=(-2.0, -2.0), spacing_m=0.1)


def test_elevation_score_on_a_synthetic_grid() -> None:
    terrain = _plane(0.2, -0.1, 0.5)
    grid = LocalGrid("m", "a", 1, res_m=0.4)
    ix, iy = np.meshgrid(np.arange(-3, 3), np.arange(-2, 2))
    cx, cy = cell_center(ix.ravel(), iy.ravel(), 0.4)
    truth = terrain.height_at(cx, cy)
    offset = np.where(np.arange(cx.size) % 2 == 0, 0.03, -0.01)  # per-cell error: RMSE sqrt(5)/100
    # two observations per cell, off-centre but symmetric: the cell mean is truth + offset
    for dx in (-0.1, 0.1):
        grid.add_stats("elevation", cx + dx, cy, truth + offset, 0.0)
    score = elevation_score(grid, terrain)
    assert score.cells == cx.size
    assert score.res_m == 0.4
    assert score.rmse_m == pytest.approx(math.sqrt(0.5 * (0.03**2 + 0.01**2)), abs=1e-6)
    assert score.bias_m == pytest.approx(0.01, abs=1e-6)


def test_elevation_score_of_an_empty_grid_is_nan() -> None:
    score = elevation_score(LocalGrid("m", "a", 1, res_m=0.4), _plane(0.0, 0.0, 0.0))
    assert score.cells == 0 and math.isnan(score.rmse_m)
