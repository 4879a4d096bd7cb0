"""The ego under a policy: a kinematic bicycle model that tracks the policy's plan at 10 Hz.

Vehicle (rear-axle kinematic bicycle, the standard low-speed car model): state (x, y, yaw, v) of
the rear axle, inputs acceleration ``a`` and path curvature ``kappa = tan(steer) / wheelbase``;
``dx/dt = v cos(yaw)``, ``dy/dt = v sin(yaw)``, ``dyaw/dt = v kappa``, ``dv/dt = a``, integrated
exactly over each 0.1 s step for constant ``a`` and ``kappa`` (arcs of a circle; a vehicle that
would pass zero speed stops where it reaches it, it never reverses). The axles sit symmetrically
about the box centre, so the box centre is ``wheelbase / 2`` ahead of the rear axle. Limits
(``VehicleConfig``): |a| <= 8 m/s^2, a jerk bound on how fast ``a`` changes, |kappa| <= the
curvature bound, a bound on how fast ``kappa`` changes, and the speed clamp.

Plan: the policy's six waypoints (ego frame at the replanning time, 0.5 ... 3.0 s) are placed in
the world; with the current position as the 0 s point they give a path of box-centre positions,
which is shifted back by ``wheelbase / 2`` along its own tangent into the path the rear axle must
follow, extended straight beyond 3 s. The station (arc length along that path) of each waypoint
at its time gives the speed profile: a monotone cubic (PCHIP) through the stations, so its first
and second derivatives are the reference speed and acceleration.

Tracking (``ControllerConfig``): pure pursuit steers the rear axle towards the point one
look-ahead distance (``min + time x speed``, clipped) further along the path than its
projection, ``kappa = 2 y / d^2`` with (x, y) that point in the vehicle frame and d its distance;
the longitudinal command is the reference acceleration plus a PD correction on speed and station,
``a = a_ref + k_v (v_ref - v) + k_s (s_ref - s)``. A plan is tracked from its start time for as long
as it is kept: past 3 s it continues at its last speed along its extension.

Everything is vectorised over the B scenarios stepped in lockstep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.interpolate import PchipInterpolator

from ccot.closedloop.config import ControllerConfig, VehicleConfig
from ccot.constants import DT_S, WAYPOINT_TIMES_S

FloatArray = npt.NDArray[np.float64]
EXTENSION_M = 200.0  # [m] straight extension of a plan beyond its last waypoint
_EPS = 1e-9


@dataclass
class BicycleState:
    """Rear-axle state of B vehicles (world frame)."""

    x: FloatArray  # (B,) [m]
    y: FloatArray  # (B,) [m]
    yaw: FloatArray  # (B,) [rad]
    speed: FloatArray  # (B,) [m/s] >= 0
    accel: FloatArray  # (B,) [m/s^2] applied over the last step
    curvature: FloatArray  # (B,) [1/m] applied over the last step

    def copy(self) -> BicycleState:
        return BicycleState(*(np.array(getattr(self, f)) for f in ("x", "y", "yaw", "speed", "accel", "curvature")))


def centre_of(state: BicycleState, rear_to_centre: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Box centre (x, y) and yaw of vehicles whose rear axle is ``state``."""
    return (state.x + rear_to_centre * np.cos(state.yaw), state.y + rear_to_centre * np.sin(state.yaw), state.yaw)


def centre_velocity(state: BicycleState, rear_to_centre: FloatArray) -> FloatArray:
    """(B, 2) [m/s] velocity of the box centre: the rear axle's plus the turn's rotation about it."""
    c, s = np.cos(state.yaw), np.sin(state.yaw)
    omega = state.speed * state.curvature
    return np.stack([state.speed * c - omega * rear_to_centre * s, state.speed * s + omega * rear_to_centre * c], axis=-1)


def bicycle_step(state: BicycleState, accel: FloatArray, curvature: FloatArray, dt: float = DT_S) -> BicycleState:
    """One exact step at constant acceleration and curvature; a vehicle never reverses."""
    v0 = state.speed
    v1 = v0 + accel * dt
    stops = v1 < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.where(stops, np.where(accel < 0, v0 * v0 / (2.0 * -np.where(accel < 0, accel, -1.0)), 0.0),
                        0.5 * (v0 + v1) * dt)
    v1 = np.maximum(v1, 0.0)
    yaw1 = state.yaw + curvature * dist
    straight = np.abs(curvature) < 1e-9
    safe_k = np.where(straight, 1.0, curvature)
    dx = np.where(straight, dist * np.cos(state.yaw), (np.sin(yaw1) - np.sin(state.yaw)) / safe_k)
    dy = np.where(straight, dist * np.sin(state.yaw), (np.cos(state.yaw) - np.cos(yaw1)) / safe_k)
    return BicycleState(state.x + dx, state.y + dy, yaw1, v1, (v1 - v0) / dt, np.asarray(curvature, dtype=np.float64))


# ----------------------------------------------------------------------------------------------
# Plans


@dataclass
class PlanTrack:
    """B plans as the controller tracks them (world frame)."""

    path: FloatArray  # (B, M, 2) the rear axle's reference path (the 0 s point, 6 waypoints, extension)
    arc: FloatArray  # (B, M) [m] arc length at each path point
    s_ref: FloatArray  # (B, G) [m] station at 0, 0.1, ..., 3.0 s after the plan's start
    v_ref: FloatArray  # (B, G) [m/s]
    a_ref: FloatArray  # (B, G) [m/s^2]
    centre_waypoints: FloatArray  # (B, 6, 2) the waypoints in the world (box-centre positions, for drawing)

    def reference(self, steps: npt.NDArray[np.int64]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) at ``steps`` 0.1 s steps after each plan's start; beyond 3 s at the last speed."""
        g_last = self.s_ref.shape[1] - 1
        rows = np.arange(steps.size)
        g = np.minimum(steps, g_last)
        over = np.maximum(steps - g_last, 0) * DT_S
        s = self.s_ref[rows, g] + over * self.v_ref[rows, g_last]
        v = self.v_ref[rows, g]
        a = np.where(steps > g_last, 0.0, self.a_ref[rows, g])
        return s, v, a

    def take(self, rows: npt.NDArray[np.int64]) -> PlanTrack:
        return PlanTrack(*(getattr(self, f)[rows] for f in ("path", "arc", "s_ref", "v_ref", "a_ref", "centre_waypoints")))

    def put(self, rows: npt.NDArray[np.int64], other: PlanTrack) -> None:
        for f in ("path", "arc", "s_ref", "v_ref", "a_ref", "centre_waypoints"):
            getattr(self, f)[rows] = getattr(other, f)


def waypoints_to_world(waypoints: FloatArray, x: FloatArray, y: FloatArray, yaw: FloatArray) -> FloatArray:
    """(B, K, 2) ego-frame waypoints (x forward, y left) -> world, the frame at (x, y, yaw)."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return np.stack([x[:, None] + c * waypoints[..., 0] - s * waypoints[..., 1],
                     y[:, None] + s * waypoints[..., 0] + c * waypoints[..., 1]], axis=-1)


def make_plans(waypoints: FloatArray, centre_x: FloatArray, centre_y: FloatArray, yaw: FloatArray,
               rear_to_centre: FloatArray, times_s: tuple[float, ...] = WAYPOINT_TIMES_S) -> PlanTrack:
    """Plans from (B, 6, 2) ego-frame waypoints given at ``times_s`` (see the module docstring).

    Args:
        waypoints: box-centre positions in the ego frame at the replanning time.
        centre_x, centre_y, yaw: the ego's box-centre pose at that time (world).
        rear_to_centre: (B,) [m] how far the box centre lies ahead of the rear axle.
    """
    b = waypoints.shape[0]
    world = waypoints_to_world(np.asarray(waypoints, dtype=np.float64), centre_x, centre_y, yaw)
    pts = np.concatenate([np.stack([centre_x, centre_y], axis=-1)[:, None], world], axis=1)  # (B, 7, 2)
    seg = np.diff(pts, axis=1)  # (B, 6, 2)
    seg_len = np.hypot(seg[..., 0], seg[..., 1])
    seg_dir = np.arctan2(seg[..., 1], seg[..., 0])
    # Tangent at each point: the mean direction of the segments meeting there; a segment too short
    # to have a direction (a stopped plan) keeps the previous direction (at the start: the ego's yaw).
    direction = np.empty((b, 6))
    prev = np.asarray(yaw, dtype=np.float64).copy()
    for j in range(6):
        prev = np.where(seg_len[:, j] > 0.05, seg_dir[:, j], prev)
        direction[:, j] = prev
    unit = np.stack([np.cos(direction), np.sin(direction)], axis=-1)  # (B, 6, 2)
    mean_in_out = unit[:, :-1] + unit[:, 1:]
    inner = np.arctan2(mean_in_out[..., 1], mean_in_out[..., 0])
    inner = np.where(np.hypot(mean_in_out[..., 0], mean_in_out[..., 1]) > 1e-6, inner, direction[:, 1:])
    tangent = np.concatenate([np.asarray(yaw, dtype=np.float64)[:, None], inner, direction[:, -1:]], axis=1)  # (B, 7)
    back = rear_to_centre[:, None, None] * np.stack([np.cos(tangent), np.sin(tangent)], axis=-1)
    rear = pts - back
    end = rear[:, -1] + EXTENSION_M * np.stack([np.cos(tangent[:, -1]), np.sin(tangent[:, -1])], axis=-1)
    path = np.concatenate([rear, end[:, None]], axis=1)  # (B, 8, 2)
    arc = np.concatenate([np.zeros((b, 1)), np.cumsum(np.hypot(*np.moveaxis(np.diff(path, axis=1), -1, 0)), axis=1)], axis=1)
    knots_t = np.concatenate([[0.0], np.asarray(times_s, dtype=np.float64)])
    station = PchipInterpolator(knots_t, arc[:, : knots_t.size].T, axis=0)
    grid = np.arange(int(round(knots_t[-1] / DT_S)) + 1) * DT_S
    s_ref = station(grid).T
    v_ref = np.maximum(station.derivative(1)(grid).T, 0.0)
    a_ref = station.derivative(2)(grid).T
    return PlanTrack(path=path, arc=arc, s_ref=s_ref, v_ref=v_ref, a_ref=a_ref, centre_waypoints=world)


def constant_velocity_waypoints(speed: FloatArray, times_s: tuple[float, ...] = WAYPOINT_TIMES_S) -> FloatArray:
    """(B, 6, 2) ego-frame waypoints straight ahead at the current speed (the plan before any answer)."""
    t = np.asarray(times_s, dtype=np.float64)
    return np.stack([speed[:, None] * t[None, :], np.zeros((speed.size, t.size))], axis=-1)


# ----------------------------------------------------------------------------------------------
# Tracking


def project_on_polylines(points: FloatArray, paths: FloatArray, arc: FloatArray) -> FloatArray:
    """(B,) arc length of each point's nearest point on its polyline (B, M, 2); the last segment extends."""
    a, ab = paths[:, :-1], np.diff(paths, axis=1)  # (B, S, 2)
    length = np.hypot(ab[..., 0], ab[..., 1])
    u = ab / np.maximum(length, _EPS)[..., None]
    rel = points[:, None, :] - a
    along = np.einsum("bsd,bsd->bs", rel, u)
    upper = np.concatenate([length[:, :-1], np.full((length.shape[0], 1), np.inf)], axis=1)
    along = np.clip(along, 0.0, upper)
    foot = a + along[..., None] * u
    dist = np.hypot(*np.moveaxis(points[:, None, :] - foot, -1, 0))
    dist = np.where(length > _EPS, dist, np.inf)
    best = np.argmin(dist, axis=1)
    rows = np.arange(points.shape[0])
    return arc[rows, best] + along[rows, best]


def point_at(paths: FloatArray, arc: FloatArray, s: FloatArray) -> FloatArray:
    """(B, 2) points at arc lengths ``s`` along polylines (B, M, 2); beyond the end along the last segment."""
    rows = np.arange(paths.shape[0])
    idx = np.clip((arc <= s[:, None]).sum(axis=1) - 1, 0, arc.shape[1] - 2)
    seg = paths[rows, idx + 1] - paths[rows, idx]
    length = arc[rows, idx + 1] - arc[rows, idx]
    frac = np.where(length > _EPS, (s - arc[rows, idx]) / np.maximum(length, _EPS), 0.0)
    frac = np.where(idx == arc.shape[1] - 2, np.maximum(frac, 0.0), np.clip(frac, 0.0, 1.0))
    return paths[rows, idx] + frac[:, None] * seg


def track(state: BicycleState, plans: PlanTrack, steps_since_plan: npt.NDArray[np.int64], vehicle: VehicleConfig,
          controller: ControllerConfig, dt: float = DT_S) -> tuple[FloatArray, FloatArray]:
    """(acceleration, curvature) commands of B vehicles tracking their plans, within the limits.

    Args:
        steps_since_plan: (B,) 0.1 s steps since each plan's start (the reference time of this step).
    """
    rear = np.stack([state.x, state.y], axis=-1)
    s_now = project_on_polylines(rear, plans.path, plans.arc)
    lookahead = np.clip(controller.lookahead_min_m + controller.lookahead_time_s * state.speed,
                        controller.lookahead_min_m, controller.lookahead_max_m)
    target = point_at(plans.path, plans.arc, s_now + lookahead)
    c, s = np.cos(state.yaw), np.sin(state.yaw)
    dx, dy = target[:, 0] - state.x, target[:, 1] - state.y
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    d2 = lx * lx + ly * ly
    kappa = np.where(d2 > 1e-6, 2.0 * ly / np.maximum(d2, 1e-6), 0.0)
    s_ref, v_ref, a_ref = plans.reference(steps_since_plan)
    accel = a_ref + controller.speed_gain_1ps * (v_ref - state.speed) + controller.station_gain_1ps2 * (s_ref - s_now)
    return limit_commands(state, accel, kappa, vehicle, dt)


def limit_commands(state: BicycleState, accel: FloatArray, kappa: FloatArray, vehicle: VehicleConfig,
                   dt: float = DT_S) -> tuple[FloatArray, FloatArray]:
    """Commands clipped to the vehicle's physical limits (rates first, then bounds, then the speed clamp)."""
    da = vehicle.max_jerk_mps3 * dt
    accel = np.clip(accel, state.accel - da, state.accel + da)
    accel = np.clip(accel, -vehicle.max_decel_mps2, vehicle.max_accel_mps2)
    accel = np.minimum(accel, (vehicle.max_speed_mps - state.speed) / dt)
    dk = vehicle.max_curvature_rate_1pms * dt
    kappa = np.clip(kappa, state.curvature - dk, state.curvature + dk)
    kappa = np.clip(kappa, -vehicle.max_curvature_1pm, vehicle.max_curvature_1pm)
    return accel, kappa


__all__ = ["BicycleState", "PlanTrack", "bicycle_step", "centre_of", "centre_velocity", "constant_velocity_waypoints",
           "limit_commands", "make_plans", "point_at", "project_on_polylines", "track", "waypoints_to_world"]
