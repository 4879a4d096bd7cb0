"""The ego's bicycle model and tracking controller: exact kinematics, physical limits, plans followed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccot.closedloop.config import ControllerConfig, VehicleConfig
from ccot.closedloop.controller import (
    BicycleState,
    bicycle_step,
    centre_of,
    limit_commands,
    make_plans,
    track,
)
from ccot.constants import WAYPOINT_TIMES_S


def _state(v=10.0, yaw=0.0, b=1):
    z = np.zeros(b)
    return BicycleState(z.copy(), z.copy(), np.full(b, yaw), np.full(b, v), z.copy(), z.copy())


def test_constant_curvature_drives_a_circle_exactly():
    st, radius = _state(v=5.0), 12.0
    steps = int(round(2 * math.pi * radius / 5.0 / 0.1))
    for _ in range(steps):
        st = bicycle_step(st, np.zeros(1), np.full(1, 1 / radius))
    # one full lap (up to the last partial step) brings the rear axle back; the heading turned 2 pi
    lap = steps * 0.1 * 5.0 / radius
    assert st.yaw[0] == pytest.approx(lap)
    assert st.x[0] == pytest.approx(radius * math.sin(lap), abs=1e-9)
    assert st.y[0] == pytest.approx(radius * (1 - math.cos(lap)), abs=1e-9)


def test_braking_stops_where_the_speed_reaches_zero_and_never_reverses():
    st = _state(v=3.0)
    st = bicycle_step(st, np.full(1, -8.0), np.zeros(1), dt=1.0)
    assert st.speed[0] == 0.0 and st.x[0] == pytest.approx(3.0**2 / (2 * 8.0))
    again = bicycle_step(st, np.full(1, -8.0), np.zeros(1))
    assert again.x[0] == st.x[0] and again.speed[0] == 0.0


def test_commands_respect_the_physical_limits():
    v = VehicleConfig()
    st = _state(v=29.9, b=4)
    st.accel[:] = [0.0, 0.0, -7.9, 8.0]
    accel, kappa = limit_commands(st, np.array([100.0, -100.0, -100.0, 100.0]), np.array([5.0, -5.0, 0.0, 0.0]), v)
    assert np.all(np.abs(accel) <= 8.0 + 1e-12)
    assert accel[1] == pytest.approx(-v.max_jerk_mps3 * 0.1)  # the jerk bound from rest
    assert accel[2] == -8.0
    assert accel[0] <= (v.max_speed_mps - 29.9) / 0.1 + 1e-9  # the speed clamp
    assert np.all(np.abs(kappa) <= v.max_curvature_rate_1pms * 0.1 + 1e-12)  # the steering rate from straight
    st.curvature[:] = [0.24, -0.24, 0.0, 0.0]
    _, kappa = limit_commands(st, np.zeros(4), np.array([5.0, -5.0, 0.0, 0.0]), v)
    assert kappa[0] == v.max_curvature_1pm and kappa[1] == -v.max_curvature_1pm


def _drive(plan_wp, st, r2c, steps):
    cx, cy, yaw = centre_of(st, r2c)
    plans = make_plans(plan_wp, cx, cy, yaw, r2c)
    out = []
    for k in range(steps):
        accel, kappa = track(st, plans, np.full(st.x.shape, k), VehicleConfig(), ControllerConfig())
        st = bicycle_step(st, accel, kappa)
        out.append(centre_of(st, r2c))
    return st, out


def test_a_constant_speed_plan_is_followed_and_continued_past_three_seconds():
    t = np.asarray(WAYPOINT_TIMES_S)
    wp = np.stack([8.0 * t, np.zeros_like(t)], axis=-1)[None]  # 8 m/s straight, from 8 m/s
    r2c = np.array([1.4])
    st, out = _drive(wp, _state(v=8.0), r2c, 50)
    assert st.speed[0] == pytest.approx(8.0, abs=0.05)
    assert out[29][0][0] == pytest.approx(1.4 + 24.0, abs=0.2)  # the 3 s waypoint, on time
    assert out[-1][0][0] == pytest.approx(1.4 + 40.0, abs=0.3) and abs(out[-1][1][0]) < 1e-6


def test_pure_pursuit_converges_to_a_laterally_offset_plan_and_brakes_to_a_stop():
    t = np.asarray(WAYPOINT_TIMES_S)
    r2c = np.array([1.4])
    offset = np.stack([6.0 * t, np.full_like(t, 1.0)], axis=-1)[None]  # the lane 1 m to the left
    _, out = _drive(offset, _state(v=6.0), r2c, 60)
    assert out[-1][1][0] == pytest.approx(1.0, abs=0.05) and abs(out[-1][2][0]) < 0.02
    stop = np.zeros((1, 6, 2))  # stop where you stand
    st, out = _drive(stop, _state(v=6.0), r2c, 40)
    assert st.speed[0] == 0.0 and out[-1][0][0] < 1.4 + 6.0**2 / (2 * 4.0)
