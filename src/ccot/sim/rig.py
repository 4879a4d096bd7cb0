"""The sensor rig of a simulated vehicle agent, in CARLA's left-handed conventions.

Frames (all CARLA style, left-handed): ego = x forward, y right, z up, origin on the road under the
vehicle centre; LiDAR = the same axes, ``lidar_height`` above the ego origin; camera = x along the
optical axis (depth), y right, z up. Camera yaw turns from +x towards +y (negative = left).

Mounting, in the LiDAR frame (x, y, z in m, yaw in deg); the Front camera follows the one real
fixture (``lidar_to_Camera_Front`` a pure translation x -2.34, z +0.3), the others are chosen to
sit on the roof edge:

============  =====  =====  =====  ====  ==========
camera          x      y      z    yaw   HFOV (deg)
============  =====  =====  =====  ====  ==========
Front          2.34   0.0   -0.3     0      70
FrontLeft      1.0   -0.6   -0.3   -55      70
FrontRight     1.0    0.6   -0.3    55      70
Back          -2.0    0.0   -0.3   180     110
BackLeft      -0.8   -0.6   -0.3  -110      70
BackRight     -0.8    0.6   -0.3   110      70
============  =====  =====  =====  ====  ==========

The infrastructure rig is a pole at a corner of the junction (format reference, section 3):
``lidar_to_ego`` is the identity and its pose, including the sensor height, is ``ego_to_world``;
its six cameras sit on the pole, 0.3 m out along their optical axes, with the vehicles' yaws and
fields of view (``INFRASTRUCTURE_MOUNTS``).

Intrinsics are stored in DeepAccident's permuted form ``K = [[cx, f, 0], [cy, 0, -f], [1, 0, 0]]``
so that ``K @ p_cam`` gives ``u = cx + f*y/x``, ``v = cy - f*z/x``; ``f = (W/2) / tan(HFOV/2)``,
``cx = W/2``, ``cy = H/2``.
"""

from __future__ import annotations

import math

import numpy as np

from ccot.data.types import CAMERAS

CAMERA_MOUNTS = {  # camera -> (x, y, z, yaw_deg, hfov_deg) in the LiDAR frame
    "Camera_Front": (2.34, 0.0, -0.3, 0.0, 70.0),
    "Camera_FrontLeft": (1.0, -0.6, -0.3, -55.0, 70.0),
    "Camera_FrontRight": (1.0, 0.6, -0.3, 55.0, 70.0),
    "Camera_Back": (-2.0, 0.0, -0.3, 180.0, 110.0),
    "Camera_BackLeft": (-0.8, -0.6, -0.3, -110.0, 70.0),
    "Camera_BackRight": (-0.8, 0.6, -0.3, 110.0, 70.0),
}
NEAR_PLANE_M = 0.1  # geometry closer to a camera than this (depth) is clipped
POLE_RADIUS_M = 0.3  # infrastructure cameras: this far out from the pole along their optical axes
INFRASTRUCTURE_MOUNTS = {
    cam: (POLE_RADIUS_M * math.cos(math.radians(yaw)), POLE_RADIUS_M * math.sin(math.radians(yaw)), -0.2, yaw, hfov)
    for cam, (_, _, _, yaw, hfov) in CAMERA_MOUNTS.items()
}


def pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4x4 transform: rotation by ``yaw`` about z, then translation (any handedness, same algebra)."""
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.eye(4)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    m[:3, 3] = (x, y, z)
    return m


def pose_matrices(x: np.ndarray, y: np.ndarray, z: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(T, 4, 4) version of :func:`pose_matrix`."""
    x, y, z, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, z, yaw)))
    m = np.zeros(x.shape + (4, 4))
    c, s = np.cos(yaw), np.sin(yaw)
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    m[..., 2, 2] = m[..., 3, 3] = 1.0
    m[..., 0, 3], m[..., 1, 3], m[..., 2, 3] = x, y, z
    return m


def focal_length(width: int, hfov_deg: float) -> float:
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def intrinsic(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Permuted 3x3 intrinsic of DeepAccident (see the module docstring)."""
    f = focal_length(width, hfov_deg)
    return np.array([[width / 2.0, f, 0.0], [height / 2.0, 0.0, -f], [1.0, 0.0, 0.0]])


def lidar_height(cfg_lidar_height: float, vehicle_height: float) -> float:
    """LiDAR height above the road: the configured height, raised above tall vehicles' roofs."""
    return max(cfg_lidar_height, vehicle_height + 0.3)


class Rig:
    """Static matrices of one agent: ``lidar_to_ego``, ``lidar_to_<cam>``, ``intrinsic_<cam>``.

    Args:
        width, height: image size [px]; the intrinsics scale with it exactly.
        lidar_z: [m] height of the LiDAR above the road (where the renderer finds the ground).
        fixed: the infrastructure rig: ``lidar_to_ego`` is the identity (the height lives in
            ``ego_to_world``) and the cameras sit on the pole (``INFRASTRUCTURE_MOUNTS``).
    """

    def __init__(self, width: int, height: int, lidar_z: float, fixed: bool = False):
        self.width, self.height, self.lidar_z, self.fixed = width, height, lidar_z, fixed
        self.lidar_to_ego = np.eye(4) if fixed else pose_matrix(0.0, 0.0, lidar_z, 0.0)
        self.lidar_to_camera: dict[str, np.ndarray] = {}
        self.intrinsic: dict[str, np.ndarray] = {}
        self.camera_in_lidar: dict[str, np.ndarray] = {}
        mounts = INFRASTRUCTURE_MOUNTS if fixed else CAMERA_MOUNTS
        for cam in CAMERAS:
            x, y, z, yaw, hfov = mounts[cam]
            cam_to_lidar = pose_matrix(x, y, z, math.radians(yaw))
            self.camera_in_lidar[cam] = cam_to_lidar
            self.lidar_to_camera[cam] = np.linalg.inv(cam_to_lidar)
            self.intrinsic[cam] = intrinsic(width, height, hfov)

    def calib_dict(self, ego_to_world: np.ndarray) -> dict[str, np.ndarray]:
        """One frame's calibration pickle content (fixed key order: deterministic bytes)."""
        d = {"ego_to_world": np.array(ego_to_world, dtype=np.float64), "lidar_to_ego": self.lidar_to_ego.copy()}
        for cam in CAMERAS:
            d[f"lidar_to_{cam}"] = self.lidar_to_camera[cam].copy()
        for cam in CAMERAS:
            d[f"intrinsic_{cam}"] = self.intrinsic[cam].copy()
        return d
