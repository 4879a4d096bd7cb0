"""The maintainers' converter logic (tests/data/maintainers_converter.py, written from the behaviour of
DeepAccident's tools/data_converter/carla_converter.py) reads a simulated five-agent root and agrees
with ccot's loader on every box.

Shims: the converter needs ``np.float``, which numpy removed in 1.24, so under the current numpy
this test sets ``np.float = float`` (the only shim numpy 2 requires; ``mmcv.load`` of a ``.pkl`` is
a plain ``pickle.load``, and the converter's other imports, nuscenes, pyquaternion, shapely and
mmdet3d, are never called on this path, so the client does not import them). The same client runs
unshimmed under a real numpy 1.x in ``scripts/check_maintainers_converter.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.data.maintainers_converter import VEHICLE_NAMES, compare_with_loader, create_carla_infos


@pytest.fixture
def np_float_shim(monkeypatch):
    if np.lib.NumpyVersion(np.__version__) >= "1.24.0":
        monkeypatch.setattr(np, "float", float, raising=False)


def test_without_the_shim_the_converter_needs_numpy_before_1_24(five_agent_root, monkeypatch):
    if np.lib.NumpyVersion(np.__version__) < "1.24.0":
        pytest.skip("this numpy still has np.float")
    monkeypatch.delattr(np, "float", raising=False)
    root, _ = five_agent_root
    with pytest.raises(AttributeError, match="float"):
        create_carla_infos(str(root))


def test_converter_reads_every_agent_and_keyframe(five_agent_root, np_float_shim):
    root, scenarios = five_agent_root
    infos = create_carla_infos(str(root))
    expected = {"train": 0, "val": 0}
    for s in scenarios:
        last = int(s.frames[-1])
        keyframes = [f for f in s.frames.tolist() if (last - f) % 5 == 0]
        expected[s.split] += len(VEHICLE_NAMES) * len(keyframes)
    assert {k: len(v) for k, v in infos.items()} == expected
    assert {i["vehicle_name"] for v in infos.values() for i in v} == set(VEHICLE_NAMES)
    rig = next(i for i in infos["train"] if i["vehicle_name"] == "infrastructure")
    assert -100 not in rig["vehicle_id"].tolist() and len(rig["gt_boxes"]) >= 1  # their dataset reads gt_boxes[0]
    np.testing.assert_array_equal(rig["lidar_to_ego_matrix"], np.eye(4))
    assert create_carla_infos(str(root), test=True) == {"test": []}  # two pairs: test.txt is empty


def test_converter_boxes_agree_with_ccot_on_every_box(five_agent_root, np_float_shim):
    root, _ = five_agent_root
    stats = compare_with_loader(str(root), create_carla_infos(str(root)))
    assert stats["mismatches"] == []
    assert set(stats["agents"]) == set(VEHICLE_NAMES)
    assert stats["self_boxes"] == 4 * stats["agents"]["ego_vehicle"]  # one per vehicle info, none for the rig
    assert stats["boxes"] > 10 * stats["infos"] / 2
    assert stats["max_pos_m"] < 1e-9 and stats["max_yaw_rad"] < 1e-12 and stats["max_size_m"] == 0.0
    assert stats["max_stored_velocity_mps"] == 0.0  # both read vx, -vy in CARLA world axes
    # ccot's default recomputes velocities from the 10 Hz positions: per component within a few cm/s
    # of the stored (here exact) values, most at the entry of a turn (measured: 0.06 m/s).
    assert stats["max_recomputed_velocity_mps"] < 0.15
    assert stats["max_ego_pose_m"] < 1e-12 and stats["max_ego_speed_header_mps"] == 0.0
