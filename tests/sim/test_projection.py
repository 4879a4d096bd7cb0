"""Pictures agree with the calibration: projections land where the labels say."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from ccot.data.types import CAMERAS
from ccot.sim.render import AgentRenderer, Look
from ccot.sim.rig import CAMERA_MOUNTS, Rig, pose_matrix
from ccot.sim.road import Junction

W, H = 320, 180


def project(rig: Rig, cam: str, p_lidar) -> tuple[float, float, float]:
    pc = rig.lidar_to_camera[cam] @ np.append(p_lidar, 1.0)
    pix = rig.intrinsic[cam] @ pc[:3]
    return pix[0] / pix[2], pix[1] / pix[2], pc[0]


@pytest.mark.parametrize("cam", CAMERAS)
def test_optical_axis_projects_to_the_image_centre(cam):
    rig = Rig(W, H, 1.94)
    x, y, z, yaw, _ = CAMERA_MOUNTS[cam]
    yaw = math.radians(yaw)
    p = np.array([x + 20 * math.cos(yaw), y + 20 * math.sin(yaw), z])  # 20 m along the optical axis
    u, v, depth = project(rig, cam, p)
    assert u == pytest.approx(W / 2) and v == pytest.approx(H / 2) and depth == pytest.approx(20.0)


def test_right_and_up_in_the_permuted_intrinsic():
    rig = Rig(W, H, 1.94)
    u, v, _ = project(rig, "Camera_Front", np.array([2.34 + 20, 1.0, -0.3 + 1.0]))  # 1 m right, 1 m up
    f = (W / 2) / math.tan(math.radians(35))
    assert u == pytest.approx(W / 2 + f / 20) and v == pytest.approx(H / 2 - f / 20)


def _decode(blob: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(blob)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.int64)


def test_car_ahead_is_drawn_where_its_box_projects():
    junction = Junction((0.0, 0.0), 0.0, (0, 1, 2, 3), 3.5, 2, 10.0)
    rig = Rig(W, H, 1.94)
    renderer = AgentRenderer(rig, junction, Look("Clear", "Noon"), 95)
    # The agent drives east on the west arm, 60 m before the junction (CARLA world = right-handed here, y = 0 line).
    lidar_to_world = pose_matrix(-60.0, 1.75, 0.0, 0.0) @ pose_matrix(0.0, 0.0, 1.94, 0.0)
    box_world = np.array([[-40.0, 1.75, 0.76, 4.6, 1.93, 1.52, 0.0]])  # a car 20 m ahead in the same lane
    rng = np.random.default_rng(0)
    empty = _decode(renderer.render(lidar_to_world, np.zeros((0, 7)), np.zeros(0, dtype=np.int64), rng)[0])
    with_car = _decode(renderer.render(lidar_to_world, box_world, np.array([1001]), rng)[0])
    centre_lidar = np.linalg.inv(lidar_to_world) @ np.append(box_world[0, :3], 1.0)
    u, v, _ = project(rig, "Camera_Front", centre_lidar[:3])
    assert u == pytest.approx(W / 2, abs=1e-6)  # straight ahead
    col, row = int(u), int(v)
    assert np.abs(with_car[row, col] - empty[row, col]).sum() > 60
    # far from the car's projection the picture is unchanged (up to JPEG noise)
    f = rig.intrinsic["Camera_Front"][0, 1]
    half_width_px = f * (1.93 / 2) / (20.0 - 2.3 - 2.34)
    far_col = int(col + 3 * half_width_px)
    assert np.abs(with_car[row, far_col] - empty[row, far_col]).sum() < 40
    # the car is not in the back camera
    back_empty = _decode(renderer.render(lidar_to_world, np.zeros((0, 7)), np.zeros(0, dtype=np.int64), rng)[3])
    back_car = _decode(renderer.render(lidar_to_world, box_world, np.array([1001]), rng)[3])
    assert np.abs(back_car - back_empty).max() < 40

