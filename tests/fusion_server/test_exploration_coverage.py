"""The planner's travel economy on the acceptance's numbers, with kinematic scouts
(fusion_server.exploration.kinematic: no simulator): 4 scouts at 0.2 m/s for 300 s on a 20 × 20 m field,
each mapping the cells within 0.5 m of its feet, re-planned every second from their positions, must hold
≥ 80 % of the 2 m blocks known and walk ≤ 240 m in all. The walk is the straight line to the target (the
cost map is flat here, so the planned path is too)."""

from __future__ import annotations

import pytest

from fusion_server.exploration.kinematic import explore

SPEED_MPS = 0.2


@pytest.mark.parametrize("starts", [
    [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)],   # a team landed in the middle
    [(-9.0, -9.0), (-8.0, -9.0), (-9.0, -8.0), (-8.0, -8.0)],  # ... or in a corner
], ids=["centre", "corner"])
def test_four_scouts_cover_80_percent_of_the_blocks_in_300_s(starts: list[tuple[float, float]]) -> None:
    run = explore(starts, duration_s=300.0, speed_mps=SPEED_MPS)
    assert run.covered >= 0.80, f"{run.covered:.0%} of the blocks known after 300 s"
    assert run.walked_m <= 4 * SPEED_MPS * 300 + 1e-6
    assert [c for _, c in run.history] == sorted(c for _, c in run.history)  # never loses ground


def test_scouts_keep_walking_and_coverage_grows_with_time() -> None:
    starts = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
    short = explore(starts, duration_s=60.0, speed_mps=SPEED_MPS)
    assert short.walked_m >= 0.9 * 4 * SPEED_MPS * 60  # scouts walk, they do not wait for targets
    assert 0.0 < short.covered < explore(starts, duration_s=150.0, speed_mps=SPEED_MPS).covered


def test_one_scout_alone_is_slower_than_four() -> None:
    one = explore([(0.0, 0.0)], duration_s=150.0)
    four = explore([(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)], duration_s=150.0)
    assert one.covered < four.covered
