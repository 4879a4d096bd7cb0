"""The IDM law and its vectorised follow-the-leader integration (ccot.idm)."""

from __future__ import annotations

import numpy as np
import pytest

from ccot.idm import IDMParams, advance, follow_leaders, idm_acceleration

P = IDMParams()  # nuPlan's defaults: T 1.5 s, s0 1 m, a 1, b 2, delta 4, braking bound 8 m/s^2


def _follow(v0, desired, leader_s, leader_v, half=2.0, steps=None):
    k = len(leader_s) if steps is None else steps
    s, v = follow_leaders(np.array([0.0]), np.array([v0]), np.full((1, k), desired), np.asarray(leader_s, float)[None],
                          np.asarray(leader_v, float)[None], np.array([half]), P)
    return s[0], v[0]


def test_free_road_accelerates_to_the_desired_speed_and_no_further():
    s, v = _follow(0.0, 10.0, np.full(600, np.nan), np.zeros(600))
    assert v[0] == pytest.approx(0.1)  # a = 1 m/s^2 from rest
    assert np.all(np.diff(v) >= -1e-12) and v.max() <= 10.0 + 1e-9
    assert v[-1] == pytest.approx(10.0, abs=0.05)


def test_steady_following_settles_at_the_idm_equilibrium_gap():
    # Leader at a constant 10 m/s, desired speed 20 m/s: gap -> (s0 + v T) / sqrt(1 - (v / v0)^4) = 16.52 m.
    k = 1500
    leader = 30.0 + 10.0 * 0.1 * np.arange(k)
    s, v = _follow(10.0, 20.0, leader, np.full(k, 10.0))
    gap = leader[-1] + 10.0 * 0.1 - s[-1] - 2.0
    assert v[-1] == pytest.approx(10.0, abs=1e-3)
    assert gap == pytest.approx(16.0 / np.sqrt(1 - 0.5**4), abs=0.05)


def test_emergency_braking_is_bounded_never_reverses_and_stops_behind_a_stopped_leader():
    k = 100
    s, v = _follow(10.0, 10.0, np.full(k, 22.0), np.zeros(k))  # bumper gap 20 m to a standing car
    acc = np.diff(np.concatenate([[10.0], v])) / 0.1
    assert acc.min() >= -P.max_brake_mps2 - 1e-9
    assert np.all(v >= 0) and np.all(np.diff(s) >= -1e-12)
    bumper_gap = 22.0 - 2.0 - s
    assert v[-1] < 0.05 and bumper_gap.min() > 0.5  # creeps to a halt near s0 = 1 m, never touches


def test_a_vehicle_whose_log_stands_still_stays_still():
    s, v = _follow(0.0, 0.0, np.full(30, np.nan), np.zeros(30))
    assert np.all(s == 0.0) and np.all(v == 0.0)


def test_a_leader_behind_the_follower_is_ignored():
    s_free, _ = _follow(5.0, 10.0, np.full(30, np.nan), np.zeros(30))
    s_behind, _ = _follow(5.0, 10.0, np.full(30, -20.0), np.zeros(30))
    np.testing.assert_array_equal(s_free, s_behind)


def test_acceleration_law_and_ballistic_step():
    # At the desired speed with a leader exactly s* ahead the two terms give -a.
    v, dv = 10.0, 0.0
    s_star = P.min_gap_m + v * P.headway_s
    assert idm_acceleration(np.array(v), np.array(10.0), np.array(s_star), np.array(dv), P) == pytest.approx(-1.0)
    s, v_new = advance(np.array([0.0]), np.array([1.0]), np.array([-8.0]), 0.5)  # stops after 0.125 s
    assert v_new[0] == 0.0 and s[0] == pytest.approx(1.0 / 16.0)
    with pytest.raises(ValueError):
        IDMParams(headway_s=0.0)
