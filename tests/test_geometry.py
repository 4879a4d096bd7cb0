"""Shared geometry: batched path projection and following, grown boxes, continuous contact (ccot.geometry)."""

from __future__ import annotations

import numpy as np

from ccot.geometry import (
    boxes_overlap,
    follow_path,
    follow_paths,
    grow_boxes,
    project_onto_path,
    project_onto_paths,
    swept_contacts,
    xy_bounds,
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


def test_grown_boxes():
    ego = np.array([[1.0, 2.0, 0.3, 4.0, 2.0]])
    np.testing.assert_allclose(grow_boxes(ego, 0.3), [[1.0, 2.0, 0.3, 4.6, 2.6]])
    assert ego[0, 3] == 4.0  # a copy


# ----------------------------------------------------------------------------------------------
# Continuous contact (swept_contacts)


def _path(*poses, size=(4.0, 2.0)):
    return np.array([[*p, *size] for p in poses], dtype=np.float64)


def test_a_box_passing_through_another_between_two_steps_is_in_contact():
    # The scene: an actor at x = 15.9, a plan at 9.9 m at t + 0.1 and 35.0 m at t + 0.2 (ego 4.6 x 2.6).
    ego = _path((0, 0, 0), (9.9, 0, 0), (35.0, 0, 0), size=(4.6, 2.6))
    actor = _path(*[(15.9, 0, 0)] * 3)
    assert not boxes_overlap(ego, actor).any()  # apart at every step
    contact, at = swept_contacts(ego, actor)
    assert contact.tolist() == [False, True]
    # first touch: the ego's front 9.9 + 2.3 + 25.1 s meets the actor's rear 13.9 (touching within 1e-9 m counts)
    assert abs(at[1] - (13.9 - 12.2) / 25.1) < 1e-10


def test_a_fast_near_miss_stays_a_miss_and_touching_counts():
    ego = _path((-50, 0, 0), (50, 0, 0))  # 100 m in one step beside a parked car
    for gap, want in ((0.01, False), (0.0, True), (-0.01, True)):
        assert swept_contacts(ego, _path(*[(0.0, 2.0 + gap, 0.0)] * 2))[0].tolist() == [want], gap
    # Past a corner: the relative path runs diagonally 1 cm outside the Minkowski sum's corner (4, 2)
    # (the bounding circles overlap all along), and 1 cm inside it.
    normal = np.array([1.0, 1.0]) / np.sqrt(2)  # from the corner, perpendicular to the path's direction (1, -1)
    for offset, want in ((0.01, False), (-0.01, True)):
        mid = np.array([4.0, 2.0]) + offset * normal
        start, end = mid + 30 * np.array([-1.0, 1.0]), mid + 30 * np.array([1.0, -1.0])
        moving = _path((*start, 0), (*end, 0))
        assert not boxes_overlap(moving, _path((0, 0, 0), (0, 0, 0))).any()
        assert swept_contacts(moving, _path((0, 0, 0), (0, 0, 0)))[0].tolist() == [want], offset


def test_a_turn_within_one_step_is_followed():
    # A 10 x 0.2 m rod turning 90 degrees about its centre within one step sweeps a quarter disc of
    # radius 5.001 (its corner's); a small box at 45 degrees is touched at neither end heading.
    rod = np.array([[0, 0, 0, 10, 0.2], [0, 0, np.pi / 2, 10, 0.2]])
    reach = np.hypot(5.0, 0.1)
    for gap, want in ((-0.01, True), (0.01, False), (1e-4, False)):
        d = (reach + 0.1 + gap) / np.sqrt(2)  # its near side faces the centre, ``gap`` beyond the corner's arc
        box = np.array([[d, d, np.pi / 4, 0.2, 0.2]] * 2)
        assert not boxes_overlap(rod, box).any()
        contact, at = swept_contacts(rod, box)
        assert contact.tolist() == [want], gap
        if want:  # the rod's corner (at 0.02 rad) reaches 45 degrees at 0.487 of the turn; 1 cm deep a little earlier
            assert 0.45 < at[0] < 0.487
    # Turning the other way (the shorter arc from 0 to -90 degrees) never comes near it.
    box = np.array([[3.55, 3.55, np.pi / 4, 0.2, 0.2]] * 2)
    assert swept_contacts(rod, box)[0].tolist() == [True]
    assert swept_contacts(rod * [1, 1, -1, 1, 1], box)[0].tolist() == [False]


def test_absent_boxes_and_contacts_at_the_steps():
    ego = _path((0, 0, 0), (1, 0, 0), (2, 0, 0))
    actor = _path((np.nan, np.nan, np.nan), (6.0, 0, 0), (6.0, 0, 0))  # appears at step 1, touched at step 2
    contact, at = swept_contacts(ego, actor)
    assert contact.tolist() == [False, True] and at[1] == 1.0  # classified at the step's end
    actor = _path((np.nan,) * 3, (4.9, 0, 0), (np.nan,) * 3)
    assert swept_contacts(ego, actor)[0].tolist() == [True, True]  # a lone pose overlapping the step-1 box
    actor[[0, 2]] = np.nan  # absent rows without a size either
    assert swept_contacts(ego, actor)[0].tolist() == [True, True]
    contact, at = swept_contacts(ego, _path(*[(0.5, 0, 0)] * 3))  # overlapping throughout
    assert contact.all() and (at == 0.0).all()


def test_swept_contacts_against_dense_sampling():
    """Random boxes, fast, some turning by up to ~2 rad in a step: every contact that 1,001 samples of the
    motion find is found, and every contact found is real (the boxes overlap, to 1 mm, within 2^-10
    of the step after the reported first touch, where a touch may last less than a sample)."""
    rng = np.random.default_rng(7)
    n = 800

    def boxes():
        p0 = rng.uniform(-6, 6, (n, 2))
        yaw0 = rng.uniform(-np.pi, np.pi, n)
        turn = rng.normal(0.0, 0.6, n) * (rng.random(n) < 0.6)
        out = np.zeros((n, 2, 5))
        out[:, 0, :2], out[:, 1, :2] = p0, p0 + rng.normal(0.0, 8.0, (n, 2))
        out[:, 0, 2], out[:, 1, 2] = yaw0, yaw0 + turn
        out[:, :, 3:] = rng.uniform(0.3, 5.0, (n, 1, 2))
        return out

    a, b = boxes(), boxes()
    contact, at = swept_contacts(a, b)
    contact, at = contact[:, 0], at[:, 0]

    def at_time(box, tau):
        turn = np.angle(np.exp(1j * (box[:, 1, 2] - box[:, 0, 2])))
        xy = box[:, None, 0, :2] + tau[..., None] * (box[:, None, 1, :2] - box[:, None, 0, :2])
        yaw = box[:, None, 0, 2] + tau * turn[:, None]
        return np.concatenate([xy, yaw[..., None], np.broadcast_to(box[:, None, 1, 3:], (*tau.shape, 2))], axis=-1)

    taus = np.broadcast_to(np.linspace(0.0, 1.0, 1001), (n, 1001))
    dense = boxes_overlap(at_time(a, taus), at_time(b, taus))
    assert contact[dense.any(axis=1)].all()
    assert 0.2 < contact.mean() < 0.6
    found = np.flatnonzero(contact)  # real: the boxes (one grown by 1 mm) overlap within 2^-10 of a step after it
    grown = b[found].copy()
    grown[..., 3:] += 2e-3
    after = at[found, None] + np.linspace(0.0, 2.0**-10, 17)[None]
    assert boxes_overlap(at_time(a[found], after), at_time(grown, after)).any(axis=1).all()
    # The first touch of a contact between the steps' poses is the first sample in contact (to a sample, and to
    # 2^-10 of the step with a turn).
    ends = boxes_overlap(a[:, 0], b[:, 0]) | boxes_overlap(a[:, 1], b[:, 1])
    between = contact & dense.any(axis=1) & ~ends
    assert between.sum() > 50
    first = taus[0][np.argmax(dense, axis=1)]
    assert (np.abs(first[between] - at[between]) <= 1e-3 + 2.0**-10).all()  # a sample, and the resolution of a turn


def test_xy_bounds_match_the_reduces_over_steps():
    """xy_bounds: np.min / np.max over the steps (NaN propagating), or np.fmin / np.fmax (NaN skipped, a
    row never seen at +-never), whatever the step count and with a third coordinate present."""
    rng = np.random.default_rng(0)
    poses = rng.normal(0.0, 20.0, (7, 31, 3))
    poses[1, 4, 0] = np.nan
    poses[2] = np.nan
    lo, hi = xy_bounds(poses)
    np.testing.assert_array_equal(lo, poses[..., :2].min(axis=1))
    np.testing.assert_array_equal(hi, poses[..., :2].max(axis=1))
    lo, hi = xy_bounds(poses, skip_nan=True)
    np.testing.assert_array_equal(lo, np.fmin.reduce(poses[..., :2], axis=1))
    np.testing.assert_array_equal(hi, np.fmax.reduce(poses[..., :2], axis=1))
    lo, hi = xy_bounds(poses, skip_nan=True, never=np.inf)
    assert np.all(lo[2] == np.inf) and np.all(hi[2] == -np.inf)
    np.testing.assert_array_equal(lo[[0, 1, 3]], np.fmin.reduce(poses[[0, 1, 3], :, :2], axis=1))
