"""Planar geometry shared by every stage: frames, oriented boxes and their overlap.

All functions are pure and vectorised with numpy broadcasting. Units: metres, radians.
The one CARLA left-handed to right-handed conversion of the project lives here
(:func:`carla_to_right_handed`); nothing else in ccot flips an axis.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Boxes overlapping by less than this are treated as touching, which counts as overlap, so
# that round-off in a rotation never turns a contact into a miss (metres).
OVERLAP_TOLERANCE_M = 1e-9


def carla_to_right_handed(xyz: FloatArray, yaw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Convert positions and yaws from CARLA's left-handed frame to ccot's right-handed one.

    CARLA (and DeepAccident's LiDAR and world frames) use x forward/east, y right/south,
    z up, with yaw turning from +x towards +y. ccot uses x forward/east, y left/north, z up,
    with yaw counter-clockwise. The conversion is y -> -y and yaw -> -yaw; it is its own
    inverse, so the simulator uses this same function to write files.

    Args:
        xyz: (..., 3) or (..., 2) positions in metres.
        yaw: (...) yaw angles in radians.

    Returns:
        (xyz, yaw) in the other handedness; new arrays, inputs untouched.
    """
    out = np.array(xyz, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out, -np.asarray(yaw, dtype=np.float64)


def velocity_carla_to_right_handed(vxy: FloatArray) -> FloatArray:
    """Convert (..., 2) velocity components from CARLA's axes to right-handed axes (vy -> -vy)."""
    out = np.array(vxy, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_of_rotation(matrix: FloatArray) -> FloatArray:
    """Yaw (radians) of the rotation part of (..., 4, 4) or (..., 3, 3) matrices: atan2(R10, R00)."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.arctan2(m[..., 1, 0], m[..., 0, 0])


def to_local_frame(
    xy: FloatArray, yaw: FloatArray, origin_xy: FloatArray, origin_yaw: float
) -> tuple[FloatArray, FloatArray]:
    """Express world positions and yaws in a frame at ``origin`` (x forward, y left).

    Args:
        xy: (..., 2) world positions, metres.
        yaw: (...) world yaws, radians.
        origin_xy: (2,) origin of the local frame in the world, metres.
        origin_yaw: heading of the local frame's x axis in the world, radians.

    Returns:
        (local_xy, local_yaw) with local_yaw wrapped to [-pi, pi).
    """
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    d = np.asarray(xy, dtype=np.float64) - np.asarray(origin_xy, dtype=np.float64)
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    return local, wrap_angle(np.asarray(yaw, dtype=np.float64) - origin_yaw)


def box_corners(x: FloatArray, y: FloatArray, yaw: FloatArray, length: FloatArray, width: FloatArray) -> FloatArray:
    """Corners of oriented rectangles, counter-clockwise from front-left: shape (..., 4, 2)."""
    x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    # Local corner offsets (front-left, back-left, back-right, front-right).
    lx = np.stack([hl, -hl, -hl, hl], axis=-1)
    ly = np.stack([hw, hw, -hw, -hw], axis=-1)
    cx = x[..., None] + c[..., None] * lx - s[..., None] * ly
    cy = y[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([cx, cy], axis=-1)


def boxes_overlap(box_a: FloatArray, box_b: FloatArray) -> npt.NDArray[np.bool_]:
    """Whether oriented rectangles overlap (touching counts), by the separating axis theorem.

    The candidate axes are the two edge directions of each box. On an axis u the boxes are
    separated when ``|u . d| > r_a + r_b``, with d the centre offset and r the box's projected
    half-extent (``half_length * |u . heading| + half_width * |u . normal|``).

    Args:
        box_a: (..., 5) rows of (x, y, yaw, length, width) in metres / radians.
        box_b: (..., 5) same layout; broadcast against ``box_a``.

    Returns:
        Boolean array of the broadcast shape. NaN in either box gives False (an absent actor).
    """
    a = np.asarray(box_a, dtype=np.float64)
    b = np.asarray(box_b, dtype=np.float64)
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    ca, sa = np.cos(a[..., 2]), np.sin(a[..., 2])
    cb, sb = np.cos(b[..., 2]), np.sin(b[..., 2])
    hla, hwa, hlb, hwb = a[..., 3] / 2, a[..., 4] / 2, b[..., 3] / 2, b[..., 4] / 2
    c = np.abs(ca * cb + sa * sb)  # |cos(yaw_b - yaw_a)|
    s = np.abs(ca * sb - sa * cb)  # |sin(yaw_b - yaw_a)|
    tol = OVERLAP_TOLERANCE_M
    with np.errstate(invalid="ignore"):
        sep = (
            (np.abs(ca * dx + sa * dy) > hla + hlb * c + hwb * s + tol)  # box a's heading axis
            | (np.abs(-sa * dx + ca * dy) > hwa + hlb * s + hwb * c + tol)  # box a's normal axis
            | (np.abs(cb * dx + sb * dy) > hlb + hla * c + hwa * s + tol)  # box b's heading axis
            | (np.abs(-sb * dx + cb * dy) > hwb + hla * s + hwa * c + tol)  # box b's normal axis
        )
        valid = ~(np.isnan(a).any(-1) | np.isnan(b).any(-1))
    return valid & ~sep
