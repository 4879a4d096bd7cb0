"""Cheap camera images that agree with the labels and the calibration.

The ground is ray-cast per pixel: every pixel below the horizon (the cameras are level, so the
horizon is the row ``cy``) hits the flat road at a point that is fixed in the agent's LiDAR frame,
precomputed once per agent; each frame moves those points to the world with the frame's
``ego_to_world @ lidar_to_ego`` and colours them by what lies there (asphalt, lane markings,
pavement, grass), blended into haze with distance. Vehicles are their 3D label boxes, projected
with ``intrinsic @ lidar_to_camera`` (the stored matrices), clipped at the near plane and drawn far
to near (painter's algorithm) with PIL. Sky and light follow the time of day, rain adds streaks.
"""

from __future__ import annotations

import functools
import io
import math

import numpy as np
from PIL import Image, ImageDraw

from ccot.data.types import CAMERAS
from ccot.geometry import box_corners
from ccot.sim.rig import NEAR_PLANE_M, Rig
from ccot.sim.road import Junction

SIDEWALK_M = 3.0  # pavement width beyond the kerb
TEXTURE_RES_M = 0.1  # ground texture cell (junction frame)
TEXTURE_HALF_M = 80.0  # the texture covers |x|, |y| <= this; farther points take the border cell (arms go on)
FOG_LEVELS = 16
# Ground classes
GRASS, PAVEMENT, ASPHALT, WHITE, YELLOW = range(5)

_BASE = {  # daylight colours (RGB)
    "grass": (92, 118, 72), "pavement": (150, 148, 142), "asphalt": (78, 80, 84),
    "white": (225, 225, 220), "yellow": (215, 180, 60),
}
_SKY = {  # (zenith, horizon)
    "Noon": ((92, 150, 225), (190, 215, 240)),
    "Sunset": ((70, 70, 130), (250, 150, 80)),
    "Night": ((5, 7, 18), (28, 30, 45)),
}
_LIGHT = {"Noon": 1.0, "Sunset": 0.78, "Night": 0.28}
_TINT = {"Noon": (1.0, 1.0, 1.0), "Sunset": (1.12, 0.92, 0.78), "Night": (0.8, 0.85, 1.1)}
_FOG_M = {"Clear": 450.0, "Cloudy": 300.0, "Wet": 300.0, "WetCloudy": 220.0, "SoftRain": 180.0,
          "MidRain": 130.0, "HardRain": 80.0}
_RAIN_STREAKS = {"SoftRain": 12, "MidRain": 30, "HardRain": 60}  # per 320x180 image
_VEHICLE_COLOURS = ((180, 30, 35), (30, 60, 150), (220, 220, 215), (25, 25, 28), (120, 122, 128),
                    (200, 160, 40), (40, 110, 60), (150, 90, 40), (90, 40, 110), (60, 150, 170))
# Box faces as corner indices: corners 0-3 bottom (front-left, back-left, back-right, front-right), 4-7 top.
_FACES = np.array([[4, 5, 6, 7], [0, 3, 7, 4], [1, 2, 6, 5], [0, 1, 5, 4], [3, 2, 6, 7]])
_FACE_SHADE = np.array([1.0, 0.8, 0.7, 0.62, 0.62])


def _mix(a, b, t):
    return tuple(float(x) * (1 - t) + float(y) * t for x, y in zip(a, b, strict=True))


class Look:
    """Colours of one weather/time-of-day preset."""

    def __init__(self, weather: str, time_of_day: str):
        self.weather, self.time_of_day = weather, time_of_day
        light, tint = _LIGHT[time_of_day], np.array(_TINT[time_of_day])
        cloudy = weather in ("Cloudy", "WetCloudy", "SoftRain", "MidRain", "HardRain")
        wet = weather != "Clear" and weather != "Cloudy"
        zenith, horizon = _SKY[time_of_day]
        if cloudy:
            grey = (120, 124, 130) if time_of_day != "Night" else (20, 21, 26)
            zenith, horizon = _mix(zenith, grey, 0.7), _mix(horizon, grey, 0.6)
        self.sky_top, self.sky_horizon = np.array(zenith), np.array(horizon)
        asphalt = _mix(_BASE["asphalt"], (45, 48, 55), 0.6) if wet else _BASE["asphalt"]
        ground = [_BASE["grass"], _BASE["pavement"], asphalt, _BASE["white"], _BASE["yellow"]]
        self.scale = light * tint * (0.85 if cloudy else 1.0)
        self.vehicle_scale = np.maximum(self.scale, 0.5)  # vehicles stay legible at night (lit streets)
        ground_rgb = np.clip(np.array(ground) * self.scale, 0, 255)
        haze = self.sky_horizon
        alpha = np.linspace(0.0, 1.0, FOG_LEVELS)[:, None]
        # lut[class * FOG_LEVELS + fog level] -> RGB
        self.ground_lut = np.clip(ground_rgb[:, None, :] * (1 - alpha) + haze * alpha, 0, 255).astype(np.uint8).reshape(-1, 3)
        self.fog_m = _FOG_M[weather]
        self.streaks = _RAIN_STREAKS.get(weather, 0)

    def vehicle_colour(self, actor_id: int) -> np.ndarray:
        return np.array(_VEHICLE_COLOURS[(actor_id * 2654435761) % 4294967296 % len(_VEHICLE_COLOURS)], dtype=np.float64)


def ground_classes(x: np.ndarray, y: np.ndarray, junction: Junction) -> np.ndarray:
    """Class (GRASS..YELLOW) of ground points given in the junction's frame (right-handed)."""
    J, Wr, lw = junction.half_size, junction.road_half_width, junction.lane_width
    has = np.array([a in junction.arms for a in range(4)])
    ax, ay = np.abs(x), np.abs(y)
    has_x = np.where(x >= 0, has[0], has[2])  # the east or west arm on this side
    has_y = np.where(y >= 0, has[1], has[3])
    in_ew = (ay <= Wr) & has_x
    in_ns = (ax <= Wr) & has_y
    corner = (ax > Wr) & (ay > Wr) & (ax <= J) & (ay <= J) & has_x & has_y
    fillet = corner & (np.hypot(J - ax, J - ay) >= J - Wr)
    road = in_ew | in_ns | fillet | ((ax <= Wr) & (ay <= Wr))
    near_ew = (ay <= Wr + SIDEWALK_M) & has_x
    near_ns = (ax <= Wr + SIDEWALK_M) & has_y
    near_j = (ax <= J + SIDEWALK_M) & (ay <= J + SIDEWALK_M) & ((has_x & (ay <= Wr + SIDEWALK_M)) | (has_y & (ax <= Wr + SIDEWALK_M)) | (has_x & has_y))
    out = np.where(near_ew | near_ns | near_j, PAVEMENT, GRASS).astype(np.uint8)
    out[road] = ASPHALT
    # Markings on the arms, outside the junction square: along = distance from the centre, off = lateral.
    for along, off, arm_road, incoming_sign in ((ax, y, in_ew & (ax > J), np.sign(x)), (ay, x, in_ns & (ay > J), -np.sign(y))):
        aoff = np.abs(off)
        yellow = arm_road & (aoff >= 0.05) & (aoff <= 0.2)
        white = arm_road & (aoff >= Wr - 0.35) & (aoff <= Wr - 0.2)
        dash = np.mod(along, 6.0) < 3.0
        for k in range(1, junction.lanes):
            white |= arm_road & (np.abs(aoff - k * lw) <= 0.08) & dash
        stop = arm_road & (along <= J + 0.5) & (np.sign(off) == incoming_sign) & (aoff >= 0.25)
        out[white | stop] = WHITE
        out[yellow] = YELLOW
    return out


@functools.lru_cache(maxsize=8)
def ground_texture(arms: tuple[int, ...], lane_width: float, lanes: int, half_size: float) -> np.ndarray:
    """(N, N) uint8 classes on a grid of the junction frame: row = y, column = x (cached per layout)."""
    junction = Junction((0.0, 0.0), 0.0, arms, lane_width, lanes, half_size)
    c = (np.arange(int(round(2 * TEXTURE_HALF_M / TEXTURE_RES_M))) + 0.5) * TEXTURE_RES_M - TEXTURE_HALF_M
    return ground_classes(c[None, :], c[:, None], junction)


class AgentRenderer:
    """Renders the six cameras of one agent; precomputes its ground rays once."""

    def __init__(self, rig: Rig, junction: Junction, look: Look, jpeg_quality: int):
        self.rig, self.junction, self.look, self.quality = rig, junction, look, jpeg_quality
        W, H = rig.width, rig.height
        self.v0 = int(math.floor(H / 2.0 + 0.5))  # first pixel row whose centre lies below the horizon
        rows = np.arange(self.v0, H) + 0.5
        cols = np.arange(W) + 0.5
        gx, gy, fog = [], [], []
        for cam in CAMERAS:
            K = rig.intrinsic[cam]
            f, cx, cy = K[0, 1], K[0, 0], K[1, 0]
            dy = (cols[None, :] - cx) / f  # camera frame ray (1, dy, dz)
            dz = -(rows[:, None] - cy) / f
            cam_to_lidar = rig.camera_in_lidar[cam]
            c = cam_to_lidar[:3, 3]
            t = (-rig.lidar_z - c[2]) / dz  # ray parameter where it meets the road (z = -lidar_z)
            R = cam_to_lidar[:3, :3]
            px = c[0] + t * (R[0, 0] * 1.0 + R[0, 1] * dy)
            py = c[1] + t * (R[1, 0] * 1.0 + R[1, 1] * dy)
            dist = t * np.sqrt(1 + dy**2 + dz**2)
            gx.append(px)
            gy.append(np.broadcast_to(py, px.shape))
            fog.append(dist)
        self.gx = np.stack(gx).ravel().astype(np.float32)
        self.gy = np.stack(gy).ravel().astype(np.float32)
        j = junction
        self.texture = ground_texture(j.arms, j.lane_width, j.lanes, j.half_size).ravel()
        self.tex_n = int(round(2 * TEXTURE_HALF_M / TEXTURE_RES_M))
        dist = np.stack(fog).ravel()
        alpha = 1.0 - np.exp(-dist / look.fog_m)
        self.fog_q = np.minimum((alpha * FOG_LEVELS).astype(np.int32), FOG_LEVELS - 1)
        top, hor = look.sky_top, look.sky_horizon
        frac = (np.arange(self.v0) + 0.5) / max(self.v0, 1)
        sky = (top[None, :] * (1 - frac[:, None]) + hor[None, :] * frac[:, None])
        self.sky = np.broadcast_to(np.clip(sky, 0, 255).astype(np.uint8)[:, None, :], (self.v0, W, 3))

    def render(self, lidar_to_world: np.ndarray, boxes_world: np.ndarray, box_ids: np.ndarray,
               rng: np.random.Generator) -> list[bytes]:
        """JPEG bytes of the six cameras, in ``CAMERAS`` order.

        Args:
            lidar_to_world: (4, 4) CARLA-world pose of the agent's LiDAR (``ego_to_world @ lidar_to_ego``).
            boxes_world: (N, 7) other actors' boxes in CARLA's world: x, y, z (centre), l, w, h, yaw.
            box_ids: (N,) their actor ids (for colours).
            rng: draws the rain streaks.
        """
        W, H = self.rig.width, self.rig.height
        # LiDAR-frame ground points -> CARLA world -> right-handed world (negate y) -> texture cell.
        A = lidar_to_world
        flip = np.diag([1.0, -1.0, 1.0])
        jc, js = math.cos(self.junction.rotation), math.sin(self.junction.rotation)
        to_local = np.array([[jc, js, 0.0], [-js, jc, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
            [[1.0, 0.0, -self.junction.center_xy[0]], [0.0, 1.0, -self.junction.center_xy[1]], [0.0, 0.0, 1.0]])
        affine = to_local @ flip @ np.array([[A[0, 0], A[0, 1], A[0, 3]], [A[1, 0], A[1, 1], A[1, 3]], [0.0, 0.0, 1.0]])
        scale = 1.0 / TEXTURE_RES_M
        m = (affine[:2] * scale).astype(np.float32)
        off = np.float32(TEXTURE_HALF_M * scale)
        n = self.tex_n
        ix = np.clip((m[0, 0] * self.gx + m[0, 1] * self.gy + (m[0, 2] + off)).astype(np.int32), 0, n - 1)
        iy = np.clip((m[1, 0] * self.gx + m[1, 1] * self.gy + (m[1, 2] + off)).astype(np.int32), 0, n - 1)
        cls = self.texture[iy * n + ix].astype(np.int32)
        ground = self.look.ground_lut[cls * FOG_LEVELS + self.fog_q].reshape(len(CAMERAS), H - self.v0, W, 3)
        polygons = self._box_polygons(lidar_to_world, boxes_world, box_ids)
        out = []
        img = np.empty((H, W, 3), dtype=np.uint8)
        img[: self.v0] = self.sky
        for k in range(len(CAMERAS)):
            img[self.v0 :] = ground[k]
            pil = Image.fromarray(img)
            draw = ImageDraw.Draw(pil)
            for pts, colour in polygons[k]:
                draw.polygon(pts, fill=colour)
            if self.look.streaks:
                self._draw_rain(draw, rng)
            buf = io.BytesIO()
            pil.save(buf, format="JPEG", quality=self.quality)
            out.append(buf.getvalue())
        return out

    def _box_polygons(self, lidar_to_world: np.ndarray, boxes_world: np.ndarray, ids: np.ndarray):
        """Per camera, the visible box faces as (pixel points, colour), far to near."""
        polygons: list[list] = [[] for _ in CAMERAS]
        if len(boxes_world) == 0:
            return polygons
        W, H = self.rig.width, self.rig.height
        corners = _box_corners_world(boxes_world)  # (N, 8, 3) CARLA world
        world_to_lidar = np.linalg.inv(lidar_to_world)
        w2c = np.stack([self.rig.lidar_to_camera[c] @ world_to_lidar for c in CAMERAS])  # (C, 4, 4)
        Ks = np.stack([self.rig.intrinsic[c] for c in CAMERAS])  # (C, 3, 3)
        pc = np.einsum("cij,nkj->cnki", w2c[:, :3, :3], corners) + w2c[:, None, None, :3, 3]  # (C, N, 8, 3)
        pix = np.einsum("cij,cnkj->cnki", Ks, pc)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = pix[..., 0] / pix[..., 2]
            v = pix[..., 1] / pix[..., 2]
        front = pc[..., 0] > NEAR_PLANE_M  # (C, N, 8)
        all_front = front.all(-1)
        outside = all_front & ((u.max(-1) < 0) | (u.min(-1) > W) | (v.max(-1) < 0) | (v.min(-1) > H))
        keep = front.any(-1) & ~outside  # (C, N)
        if not keep.any():
            return polygons
        q = pc[:, :, _FACES]  # (C, N, 5, 4, 3)
        fc = q.mean(axis=3)
        e1, e2 = q[..., 1, :] - q[..., 0, :], q[..., 3, :] - q[..., 0, :]
        normal = np.stack([e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1],
                           e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2],
                           e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]], axis=-1)
        centre = pc.mean(axis=2)  # (C, N, 3)
        outward = np.sum(normal * (fc - centre[:, :, None, :]), axis=-1)
        facing = (np.sum(normal * fc, axis=-1) * np.sign(outward)) < 0  # camera at the origin
        facing &= keep[..., None]
        dist = np.linalg.norm(centre, axis=-1)  # (C, N)
        base = np.stack([self.look.vehicle_colour(int(i)) for i in ids]) * self.look.vehicle_scale  # (N, 3)
        colours = np.clip(base[:, None, :] * _FACE_SHADE[None, :, None], 0, 255).astype(int).tolist()
        uf, vf = u[:, :, _FACES], v[:, :, _FACES]  # (C, N, 5, 4)
        for c in range(len(CAMERAS)):
            for i in np.flatnonzero(keep[c])[np.argsort(-dist[c, keep[c]], kind="stable")].tolist():
                for f in np.flatnonzero(facing[c, i]).tolist():
                    if all_front[c, i]:
                        pts = list(zip(uf[c, i, f].tolist(), vf[c, i, f].tolist(), strict=True))
                    else:
                        clipped = _clip_near(q[c, i, f])
                        if len(clipped) < 3:
                            continue
                        cp = clipped @ Ks[c].T
                        pts = list(zip((cp[:, 0] / cp[:, 2]).tolist(), (cp[:, 1] / cp[:, 2]).tolist(), strict=True))
                    polygons[c].append((pts, tuple(colours[i][f])))
        return polygons

    def _draw_rain(self, draw: ImageDraw.ImageDraw, rng: np.random.Generator) -> None:
        W, H = self.rig.width, self.rig.height
        n = max(1, int(round(self.look.streaks * W * H / (320 * 180))))
        xy = rng.uniform(0, 1, size=(n, 2)) * (W, H)
        length = rng.uniform(0.03, 0.08, size=n) * H
        shade = tuple(int(c) for c in np.clip(self.look.sky_horizon * 0.9 + 30, 0, 255))
        for (x, y), ln in zip(xy.tolist(), length.tolist(), strict=True):
            draw.line([(x, y), (x - 0.15 * ln, y + ln)], fill=shade, width=1)


def _box_corners_world(boxes: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners of (N, 7) boxes x, y, z, l, w, h, yaw (any handedness)."""
    if len(boxes) == 0:
        return np.zeros((0, 8, 3))
    x, y, z, ln, w, h, yaw = (boxes[:, i] for i in range(7))
    c2 = box_corners(x, y, yaw, ln, w)  # (N, 4, 2)
    bottom = np.concatenate([c2, (z - h / 2)[:, None, None].repeat(4, 1)], axis=-1)
    top = np.concatenate([c2, (z + h / 2)[:, None, None].repeat(4, 1)], axis=-1)
    return np.concatenate([bottom, top], axis=1)


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Clip a convex polygon (M, 3), camera frame, to depth x >= NEAR_PLANE_M (Sutherland-Hodgman)."""
    out = []
    n = len(poly)
    for j in range(n):
        a, b = poly[j], poly[(j + 1) % n]
        ina, inb = a[0] >= NEAR_PLANE_M, b[0] >= NEAR_PLANE_M
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR_PLANE_M - a[0]) / (b[0] - a[0])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))
