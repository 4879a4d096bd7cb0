"""simulate -> write -> ccot.data.deepaccident.load_scenario recovers the simulator's ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario

POS_TOL_M = 0.01
YAW_TOL_RAD = 1e-3
SPEED_TOL_MPS = 0.05
DT = 0.1


def _yaw_err(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.fixture(scope="module")
def loaded(sim_root):
    root, scenarios = sim_root
    refs = {r.key: r for r in discover_scenarios(root)}
    assert set(refs) == {s.key for s in scenarios}
    out = []
    for s in scenarios:
        for agent, view in s.agents.items():
            out.append((s, view, load_scenario(refs[s.key], LoaderConfig(agent=agent)), refs[s.key]))
    return out


def test_scenarios_splits_and_metadata(loaded):
    for s, _, sc, ref in loaded:
        assert ref.split == s.split
        assert np.array_equal(sc.frames, s.frames)
        assert sc.collision_frame == s.collision_frame
        assert dataclasses.asdict(sc.meta) == dataclasses.asdict(s.meta)


def test_ego_track(loaded):
    for s, view, sc, _ in loaded:
        np.testing.assert_allclose(sc.ego.xyz, view.ego.xyz, atol=POS_TOL_M, rtol=0)
        assert _yaw_err(sc.ego.yaw, view.ego.yaw).max() < YAW_TOL_RAD
        np.testing.assert_allclose(sc.ego.size, view.ego.size, atol=1e-12)
        err = np.abs(sc.ego.speed - view.ego.speed)
        assert err.max() < SPEED_TOL_MPS, (s.key, view.agent)  # ends included (second-order one-sided)
        np.testing.assert_allclose(sc.ego.stored_velocity, view.ego.velocity, atol=1e-9)


def test_actor_tracks(loaded):
    for s, view, sc, _ in loaded:
        truth = view.actors
        assert np.array_equal(sc.actors.ids, truth.ids)
        assert sc.actors.categories == truth.categories
        assert np.array_equal(sc.actors.is_static, truth.is_static)
        assert np.array_equal(sc.actors.present, truth.present)
        np.testing.assert_allclose(sc.actors.sizes, truth.sizes, atol=1e-12)
        p = truth.present
        np.testing.assert_allclose(sc.actors.xyz[p], truth.xyz[p], atol=POS_TOL_M, rtol=0)
        assert _yaw_err(sc.actors.yaw[p], truth.yaw[p]).max() < YAW_TOL_RAD
        speed = np.linalg.norm(sc.actors.velocity, axis=-1)
        # Every sample with a neighbour, track ends included; isolated samples keep the stored value.
        has_neighbour = p & (np.pad(p[:, 1:], ((0, 0), (0, 1))) | np.pad(p[:, :-1], ((0, 0), (1, 0))))
        assert np.abs(speed[has_neighbour] - truth.speed[has_neighbour]).max() < SPEED_TOL_MPS, (s.key, view.agent)
        np.testing.assert_array_equal(sc.actors.num_lidar_pts, truth.num_lidar_pts)
        np.testing.assert_array_equal(sc.actors.visible, truth.visible)


def test_both_agents_see_the_same_world(loaded):
    by_key = {}
    for s, _, sc, _ in loaded:
        by_key.setdefault(s.key, {})[sc.agent] = sc
    for views in by_key.values():
        ego, other = views["ego_vehicle"], views["other_vehicle"]
        ego_id = ego.meta.agent_ids["ego"]
        k = other.actors.index_of(ego_id)
        p = other.actors.present[k]
        np.testing.assert_allclose(other.actors.xyz[k, p, :2], ego.ego.xyz[p, :2], atol=POS_TOL_M)


def test_the_infrastructure_rig_sees_the_same_world_and_stands_still(loaded):
    by_key = {}
    for s, _, sc, _ in loaded:
        by_key.setdefault(s.key, {})[sc.agent] = sc
    for views in by_key.values():
        rig, ego = views["infrastructure"], views["ego_vehicle"]
        assert rig.is_fixed_rig and not ego.is_fixed_rig
        assert rig.ego.speed.max() < 1e-9 and not rig.ego.size.any()
        np.testing.assert_allclose(rig.ego.xyz, rig.ego.xyz[:1].repeat(rig.num_frames, 0))
        np.testing.assert_allclose(rig.ego.xyz[:, 2], 3.6)
        for role in ("ego", "other", "ego_behind", "other_behind"):
            k = rig.actors.index_of(rig.meta.agent_ids[role])
            assert k is not None, role
        k = rig.actors.index_of(ego.meta.agent_ids["ego"])
        p = rig.actors.present[k]
        assert p[-10:].all()  # the pair is near the junction at the end
        np.testing.assert_allclose(rig.actors.xyz[k, p, :2], ego.ego.xyz[p, :2], atol=POS_TOL_M)
