"""Waypoint following: heading and speed toward the next waypoint, references on the terrain plane.

The yaw reference turns toward the waypoint at a bounded rate and never leads the body by more than
``yaw_lead_max_rad``; the velocity reference lies in the terrain plane estimated from the footholds;
the xy position reference integrates it but stays within ``pos_err_max_m`` of the base (a stumble
does not wind the PD up); the height reference is ``height_m`` above the plane (normal to it), reached
smoothly from the spawn height during the initial stand.

The route may change while the scout walks (``set_route``: an exploring scout's new task): the
navigator then heads for the first waypoint past the point of the new route nearest the base, so a
path planned from a slightly older position never sends the scout back to its start; the yaw and
position references carry on from where they are (no jump in the commands).

**Hazard retreat** (opt-in, :attr:`Navigator.hazard`; an exploring scout sets it): a proprioceptive scout
feels a crater only once its feet land on the wall, and the trot neither stands on nor climbs out of a
25-30° crater floor. So when the terrain plane under the feet drops more than ``downhill_deg`` along the
heading, or tilts more than ``tilt_deg`` any way, the navigator stops following its route and walks
*backwards* along its own recent track (``back_m``; the ground it just stood on, which it knows it can
walk) without turning on the slope, then stops with :attr:`Navigator.retreated` set, so the task can be
given up for the hazard (docs/design.md "Team exploration").
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sim_fleet.control.params import TrotParams
from sim_fleet.control.plane import PlaneEstimate
from sim_fleet.control.state import BodyState, Reference


def wrap_rad(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class HazardConfig:
    """When and how far a navigating scout backs off steep ground (its own plane estimate only)."""

    downhill_deg: float = 12.0
    """Plane slope down along the heading that starts a retreat: the lunar undulation's slopes are capped at
    15° but a walk meets them rarely and mostly gentler; a crater wall reaches this within about 0.2 m of
    its crest, where the scout can still back out (at 25° it slides in)."""
    tilt_deg: float = 18.0
    """Plane slope in any direction that starts a retreat (sideways on a crater wall)."""
    back_m: float = 1.2
    """Length of the scout's own track it walks back: clear of the rim it felt."""
    track_spacing_m: float = 0.1
    """Spacing of the remembered track points."""
    track_len: int = 60
    """Remembered track points (6 m: more than ``back_m``)."""
    settle_s: float = 1.5
    """No retreat starts within this time of the walk starting or of a retreat ending (the plane estimate
    settles on the first footholds; the scout just backed off the slope it is turning away from)."""

    def __post_init__(self) -> None:
        for name in ("downhill_deg", "tilt_deg", "back_m", "track_spacing_m", "settle_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"HazardConfig.{name} must be finite and > 0, got {value!r}")
        if self.track_len < 2:
            raise ValueError(f"HazardConfig.track_len must be >= 2, got {self.track_len}")


def steep(coef: np.ndarray, yaw_rad: float, config: HazardConfig) -> bool:
    """Whether the plane ``z = a x + b y + c`` (``coef``) is too steep to walk on heading ``yaw_rad``."""
    a, b = float(coef[0]), float(coef[1])
    down = -(a * math.cos(yaw_rad) + b * math.sin(yaw_rad))
    return down > math.tan(math.radians(config.downhill_deg)) or math.hypot(a, b) > math.tan(
        math.radians(config.tilt_deg))


def back_track(track: list[np.ndarray], here: np.ndarray, back_m: float) -> list[np.ndarray]:
    """The track walked backwards from ``here``: its points newest first until ``back_m`` of track
    (fewer when the track is shorter); empty for an empty track."""
    out: list[np.ndarray] = []
    last, walked = here, 0.0
    for p in reversed(track):
        step = math.hypot(*(p - last))
        if step < 1e-9:
            continue
        if walked + step >= back_m:
            out.append(last + (p - last) * ((back_m - walked) / step))
            return out
        walked += step
        out.append(p)
        last = p
    return out


def thin_path(path: list[tuple[float, float]], spacing_m: float) -> list[tuple[float, float]]:
    """``path`` with waypoints at least ``spacing_m`` apart (the first and the last kept): a planner's
    cell-by-cell polyline becomes legs the trot can steer along without zig-zagging."""
    if len(path) <= 2:
        return list(path)
    out = [path[0]]
    for p in path[1:-1]:
        if math.hypot(p[0] - out[-1][0], p[1] - out[-1][1]) >= spacing_m:
            out.append(p)
    last = path[-1]
    if len(out) > 1 and math.hypot(last[0] - out[-1][0], last[1] - out[-1][1]) < 0.5 * spacing_m:
        out.pop()
    out.append(last)
    return out


def nearest_leg_end(route: list[np.ndarray], xy: np.ndarray) -> int:
    """Index of the end waypoint of the route's leg nearest ``xy`` (0 for a one-point route)."""
    if len(route) < 2:
        return 0
    best_d, best_i = math.inf, 1
    for i in range(len(route) - 1):
        a, b = route[i], route[i + 1]
        ab = b - a
        ll = float(ab @ ab)
        u = 0.0 if ll == 0.0 else min(1.0, max(0.0, float((xy - a) @ ab) / ll))
        d = math.hypot(*(a + u * ab - xy))
        if d < best_d:
            best_d, best_i = d, i + 1
    return best_i


class Navigator:
    """Follows ``route`` (world (x, y) waypoints) at ``speed_mps``; holds the yaw and position references."""

    def __init__(self, route: list[np.ndarray], speed_mps: float, params: TrotParams, height_m: float,
                 pos: np.ndarray, yaw_rad: float) -> None:
        self.route = route
        self.speed = speed_mps
        self.p = params
        self.height_m = height_m  # base above the terrain plane
        self.wp_index = 0
        self.reached_goal = False
        self.yaw_ref = yaw_rad
        self.p_ref = pos.copy()
        self.z0 = float(pos[2])
        self.last_xy = pos[0:2].copy()
        """The base position (estimate) of the last tick: where a new route is joined."""
        self.hazard: HazardConfig | None = None
        """Retreat from steep ground (None: never; the module docstring)."""
        self.retreat: list[np.ndarray] = []
        """Points of the own track being walked back (empty: not retreating)."""
        self.retreated = False
        """The last route ended in a retreat (cleared by :meth:`set_route`)."""
        self.retreats = 0
        self.hazard_xy: np.ndarray | None = None
        """Where the last retreat started."""
        self._track: deque[np.ndarray] = deque()
        self._calm_from_s = 0.0

    def set_route(self, route: list[np.ndarray]) -> None:
        """Follow ``route`` from now on, joining it past the point nearest :attr:`last_xy`. A retreat under
        way is finished first (and then ends the route: the scout stops, :attr:`retreated` set)."""
        if not route:
            raise ValueError("a route needs at least one waypoint")
        self.route = route
        self.wp_index = nearest_leg_end(route, self.last_xy)
        self.reached_goal = False
        self.retreated = False

    def _steer(self, pos: np.ndarray, t_run_s: float) -> tuple[float, float]:
        """``(speed, yaw_rate)`` toward the current waypoint; advances past reached waypoints. (Plain
        floats: numpy's elementwise differences, the same bits.)"""
        prm = self.p
        ramp = min(1.0, (t_run_s - prm.stand_s) / prm.ramp_s)
        px, py = pos[0:2].tolist()
        gx, gy = self.route[self.wp_index].tolist()
        dx, dy = gx - px, gy - py
        dist = math.hypot(dx, dy)
        while dist < prm.waypoint_tol_m and self.wp_index < len(self.route) - 1:
            self.wp_index += 1
            gx, gy = self.route[self.wp_index].tolist()
            dx, dy = gx - px, gy - py
            dist = math.hypot(dx, dy)
        if dist < prm.waypoint_tol_m and self.wp_index == len(self.route) - 1:
            self.reached_goal = True
        if self.reached_goal:
            return 0.0, 0.0
        err = wrap_rad(math.atan2(dy, dx) - self.yaw_ref)
        yaw_rate = max(-prm.yaw_rate_max, min(prm.yaw_rate_max, prm.yaw_gain * err))
        speed = self.speed * ramp * max(0.0, math.cos(err)) * min(1.0, dist / prm.slow_down_m)
        return speed, yaw_rate

    def _remember(self, xy: np.ndarray) -> None:
        cfg = self.hazard
        assert cfg is not None
        track = self._track
        if not track or math.hypot(*(xy - track[-1])) >= cfg.track_spacing_m:
            track.append(xy.copy())
            while len(track) > cfg.track_len:
                track.popleft()

    def _guard(self, state: BodyState, plane: PlaneEstimate) -> None:
        """Start a retreat when the ground ahead turned steep (see :class:`HazardConfig`)."""
        cfg = self.hazard
        if cfg is None or self.retreat or self.reached_goal:
            return
        xy = state.pos[0:2]
        self._remember(xy)
        prm = self.p
        if state.t_run_s < prm.stand_s + cfg.settle_s or state.t_s < self._calm_from_s:
            return
        if steep(plane.coef, self.yaw_ref, cfg):
            # the retreat ends within waypoint_tol_m of its last point: aim that much farther back
            back = back_track(list(self._track), xy.copy(), cfg.back_m + prm.waypoint_tol_m)
            if back:
                for _ in range(len(back) - 1):  # the track walked back is not walked back again
                    if self._track:
                        self._track.pop()
                self.retreat = back
                self.retreats += 1
                self.hazard_xy = xy.copy()

    def _steer_back(self, state: BodyState) -> tuple[float, float]:
        """``(speed, yaw_rate)`` walking backwards to the next retreat point: the body faces away from it
        and turns only as much as the track bends."""
        prm, pos = self.p, state.pos
        d = self.retreat[0] - pos[0:2]
        dist = math.hypot(d[0], d[1])
        while dist < prm.waypoint_tol_m and len(self.retreat) > 1:
            self.retreat.pop(0)
            d = self.retreat[0] - pos[0:2]
            dist = math.hypot(d[0], d[1])
        if dist < prm.waypoint_tol_m:  # backed off: stop here, the task is given up for the hazard
            self.retreat = []
            self.retreated = True
            self.reached_goal = True
            self.route = [pos[0:2].copy()]
            self.wp_index = 0
            self._calm_from_s = state.t_s + (self.hazard.settle_s if self.hazard else 0.0)
            return 0.0, 0.0
        err = wrap_rad(math.atan2(d[1], d[0]) + math.pi - self.yaw_ref)
        yaw_rate = max(-prm.yaw_rate_max, min(prm.yaw_rate_max, prm.yaw_gain * err))
        speed = -self.speed * max(0.0, math.cos(err)) * min(1.0, dist / prm.slow_down_m + 0.5)
        return speed, yaw_rate

    def _height(self, state: BodyState, plane: PlaneEstimate, normal: np.ndarray) -> float:
        """Base height reference: above the plane, rising smoothly from the spawn height at first."""
        prm = self.p
        x, y, _ = state.pos.tolist()
        z_target = plane.height(x, y) + self.height_m / normal[2]
        if state.t_run_s < prm.stand_s:
            rise = min(1.0, state.t_run_s / (prm.rise_frac * prm.stand_s))
            z_target = self.z0 + (z_target - self.z0) * rise
        return z_target

    def update(self, state: BodyState, walking: bool, plane: PlaneEstimate, normal: np.ndarray) -> Reference:
        """This tick's references (``walking``: the gait runs, so the body may move)."""
        prm, pos, dt = self.p, state.pos, state.dt_s
        self.last_xy = pos[0:2].copy()
        if walking:
            self._guard(state, plane)
        if not walking:
            speed, yaw_rate = 0.0, 0.0
        elif self.retreat:
            speed, yaw_rate = self._steer_back(state)
        else:
            speed, yaw_rate = self._steer(pos, state.t_run_s)
        self.yaw_ref += yaw_rate * dt
        lead = max(-prm.yaw_lead_max_rad, min(prm.yaw_lead_max_rad, wrap_rad(self.yaw_ref - state.yaw_rad)))
        self.yaw_ref = state.yaw_rad + lead
        cy, sy = math.cos(self.yaw_ref), math.sin(self.yaw_ref)
        a, b, _ = plane.coef.tolist()
        slope_f = a * cy + b * sy
        slope_l = -a * sy + b * cy
        vx, vy = speed * cy, speed * sy
        v_ref = np.array([vx, vy, speed * slope_f])
        # the xy reference, on plain floats (numpy's elementwise operations, the same bits)
        p_ref = self.p_ref
        rx, ry, _ = p_ref.tolist()
        rx += vx * dt
        ry += vy * dt
        bx, by = pos[0:2].tolist()
        ex, ey = rx - bx, ry - by
        en = math.hypot(ex, ey)
        if en > prm.pos_err_max_m:
            k = prm.pos_err_max_m / en
            rx, ry = bx + ex * k, by + ey * k
        p_ref[0] = rx
        p_ref[1] = ry
        p_ref[2] = self._height(state, plane, normal)
        return Reference(yaw_rad=self.yaw_ref, yaw_rate=yaw_rate, cos_yaw=cy, sin_yaw=sy, slope_fwd=slope_f,
                         slope_left=slope_l, v_ref=v_ref, p_ref=p_ref)
