"""Shared geometry: batched path projection and following, grown-box contact (ccot.geometry)."""

from __future__ import annotations

import numpy as np

from ccot.geometry import (
    first_contact_step,
    follow_path,
    follow_paths,
    grow_boxes,
    project_onto_path,
    project_onto_paths,
)


def _smooth_paths(rng, count=40, points=31):
    paths = []
    for k in range(count):
        t = np.arange(points) * 0.1
        v = rng.uniform(0.5, 12) * np.clip(1 - rng.uniform(0, 0.3) * t, 0.1, None)
        s = np.concatenate([[0], np.cumsum(v[:-1] * 0.1)])
        radius = [np.inf, 11.75, -15.0][k % 3]
        xy = np.column_stack([s, np.zeros_like(s)]) if np.isinf(radius) else \
            np.column_stack([radius * np.sin(s / radius), radius * (1 - np.cos(s / radius))])
        th = rng.uniform(-3, 3)
        rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        paths.append(xy @ rot + rng.uniform(-20, 20, 2))
    return np.array(paths)


def test_batched_projection_agrees_with_the_exhaustive_one():
    rng = np.random.default_rng(1)
    paths = _smooth_paths(rng)
    pts = paths[:, rng.integers(0, 31, 25)] + rng.normal(0, 1.0, (len(paths), 25, 2))
    s2, lat2, yaw2 = project_onto_paths(pts, paths)
    for p in range(len(paths)):
        s1, lat1, yaw1 = project_onto_path(pts[p], paths[p])
        np.testing.assert_allclose(s2[p], s1, atol=0.02)
        np.testing.assert_allclose(lat2[p], lat1, atol=0.02)


def test_projection_beyond_the_end_follows_the_extended_last_segment_and_skips_repeats():
    path = np.array([[[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0]]])
    s, lat, yaw = project_onto_paths(np.array([[[5.0, 1.5], [0.5, -0.5]]]), path)
    np.testing.assert_allclose(s[0], [5.0, 0.5])
    np.testing.assert_allclose(lat[0], [1.5, -0.5])
    np.testing.assert_allclose(yaw[0], [0.0, 0.0])
    s, _, _ = project_onto_paths(np.zeros((1, 1, 2)), np.zeros((1, 4, 2)))  # a stopped vehicle: no path
    assert np.isnan(s).all()


def test_batched_follow_agrees_with_the_single_path_version():
    rng = np.random.default_rng(2)
    paths = _smooth_paths(rng, count=10)
    yaws = np.arctan2(np.gradient(paths[..., 1], axis=1), np.gradient(paths[..., 0], axis=1))
    d = rng.uniform(0, 40, (10, 7))
    xy2, yaw2 = follow_paths(paths, yaws, d)
    for p in range(10):
        xy1, yaw1 = follow_path(paths[p], yaws[p], d[p])
        np.testing.assert_allclose(xy2[p], xy1, atol=1e-9)
        np.testing.assert_allclose(yaw2[p], yaw1, atol=1e-9)


def test_first_contact_step_and_grown_boxes():
    ego = np.zeros((2, 5, 5))
    ego[..., 3:] = (4.0, 2.0)
    ego[0, :, 0] = np.arange(5) * 1.0  # rollout 0 drives forward 1 m a step, rollout 1 stands
    actors = np.full((2, 5, 5), np.nan)
    actors[0, :, :] = (7.3, 0.0, 0.0, 4.0, 2.0)  # standing 7.3 m ahead
    actors[1, 2:, :] = (0.0, 2.3, 0.0, 4.0, 2.0)  # appears beside the ego at step 2, 0.3 m from its side
    step, actor = first_contact_step(grow_boxes(ego, 0.3), actors)
    # rollout 0 would meet the standing car (front x + 2.3 >= 7.3 - 2) at step 3; it touches the side car at step 2 first
    assert step.tolist() == [2, 2] and actor.tolist() == [1, 1]
    step, actor = first_contact_step(grow_boxes(ego, 0.2999), actors)
    assert step.tolist() == [4, -1] and actor.tolist() == [0, -1]  # front x + 2.2999 >= 5.3 from x = 4
    np.testing.assert_allclose(grow_boxes(ego, 0.3)[0, 0, 3:], [4.6, 2.6])
