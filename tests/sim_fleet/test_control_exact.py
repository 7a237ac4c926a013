"""The controller's plain-float rewrites give the numpy expressions' bits (speed only, no behaviour
change): the swing cycloid against the numpy formula it replaced, on random inputs."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_fleet.control.swing import TWO_PI, cycloid, cycloid_xyz

coord = st.floats(-20.0, 20.0, allow_nan=False)
vec3 = st.tuples(coord, coord, coord)


def _cycloid_numpy(p0: np.ndarray, p1: np.ndarray, height: float, s: float, duration: float, late_s: float,
                   probe_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """The numpy formula the swing legs used before (the reference)."""
    if s >= 1.0:
        p = p1.copy()
        p[2] -= probe_speed * late_s
        return p, np.array([0.0, 0.0, -probe_speed if late_s > 0.0 else 0.0])
    ang = TWO_PI * s
    c = s - math.sin(ang) / TWO_PI
    cd = (1.0 - math.cos(ang)) / duration
    d = p1 - p0
    p = p0 + d * c
    v = d * cd
    p[2] += 0.5 * height * (1.0 - math.cos(ang))
    v[2] += height * math.pi * math.sin(ang) / duration
    return p, v


@settings(max_examples=300, deadline=None)
@given(p0=vec3, p1=vec3, height=st.floats(0.0, 0.3), s=st.floats(0.0, 1.5), duration=st.floats(0.05, 1.0),
       late_s=st.floats(0.0, 0.5), probe=st.floats(0.0, 1.0))
def test_cycloid_xyz_is_the_numpy_formula_bit_for_bit(p0: tuple[float, float, float],
                                                      p1: tuple[float, float, float], height: float, s: float,
                                                      duration: float, late_s: float, probe: float) -> None:
    want_p, want_v = _cycloid_numpy(np.array(p0), np.array(p1), height, min(s, 1.0), duration, late_s, probe)
    got_p, got_v = cycloid_xyz(p0, p1, height, min(s, 1.0), duration, late_s, probe)
    assert np.array_equal(np.array(got_p), want_p) and np.array_equal(np.array(got_v), want_v)
    arr_p, arr_v = cycloid(np.array(p0), np.array(p1), height, min(s, 1.0), duration, late_s, probe)
    assert np.array_equal(arr_p, want_p) and np.array_equal(arr_v, want_v)
