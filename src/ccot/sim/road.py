"""Junction layout and vehicle paths (straight lines and circular arcs), in ccot's right-handed frame.

A junction has up to four arms, indexed by the direction they leave the centre: 0 east, 1 north,
2 west, 3 south (in the junction's own frame; the world frame rotates it by a multiple of 90 deg).
Traffic drives on the right, ``lanes_per_direction`` lanes each way, lane ``i`` centred
``(i + 0.5) * lane_width`` to the right of the road's centre line. The junction square is
``|x|, |y| <= J`` (``junction_half_size_m``); paths enter and leave it at distance J from the centre.

A :class:`Path` is a chain of segments parametrised by arc length ``s``; beyond either end it is
extended along its end tangents, so any ``s`` has a pose.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

APPROACH_M = 250.0  # path length before the junction centre (and after it): far beyond any recording
DIRECTIONS = ("straight", "left", "right")


@dataclass(frozen=True)
class Segment:
    x0: float
    y0: float
    heading0: float  # [rad]
    length: float  # [m]
    curvature: float  # [1/m], 0 for a straight line, > 0 turning left


class Path:
    """A chain of line and arc segments, evaluated vectorised over arc length."""

    def __init__(self, segments: list[Segment]):
        if not segments or segments[0].curvature != 0.0 or segments[-1].curvature != 0.0:
            raise ValueError("a path must start and end with a straight segment")
        self.segments = segments
        self.starts = np.cumsum([0.0] + [seg.length for seg in segments[:-1]])
        self.length = float(self.starts[-1] + segments[-1].length)
        self._x0 = np.array([g.x0 for g in segments])
        self._y0 = np.array([g.y0 for g in segments])
        self._h0 = np.array([g.heading0 for g in segments])
        self._k = np.array([g.curvature for g in segments])

    def pose(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) at arc lengths ``s`` (any shape)."""
        s = np.asarray(s, dtype=np.float64)
        i = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.segments) - 1)
        d = s - self.starts[i]
        x0, y0, h0, k = self._x0[i], self._y0[i], self._h0[i], self._k[i]
        # Outside the path, extend along the end tangents (first and last segments are lines).
        h = h0 + k * d
        safe_k = np.where(k == 0.0, 1.0, k)
        x_arc = x0 + (np.sin(h) - np.sin(h0)) / safe_k
        y_arc = y0 - (np.cos(h) - np.cos(h0)) / safe_k
        x = np.where(k == 0.0, x0 + d * np.cos(h0), x_arc)
        y = np.where(k == 0.0, y0 + d * np.sin(h0), y_arc)
        return x, y, h

    def curvature(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        i = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.segments) - 1)
        inside = (s >= 0.0) & (s <= self.length)
        return np.where(inside, self._k[i], 0.0)


@dataclass(frozen=True)
class Maneuver:
    """One way through the junction: from arm ``arm_in`` in lane ``lane_in`` to ``arm_out``/``lane_out``."""

    arm_in: int
    direction: str  # straight / left / right
    lane_in: int  # 0 = innermost lane
    lane_out: int

    @property
    def arm_out(self) -> int:
        return exit_arm(self.arm_in, self.direction)


def exit_arm(arm_in: int, direction: str) -> int:
    """Arm a vehicle leaves by: arriving from arm k it heads k*90+180 deg; left adds 90 deg."""
    return (arm_in + {"straight": 2, "left": 3, "right": 1}[direction]) % 4


def spawn_side(ego_arm: int, other_arm: int) -> str:
    """Where the other vehicle comes from, seen by the ego approaching the junction."""
    return {2: "opposite", 3: "left", 1: "right"}[(other_arm - ego_arm) % 4]


@dataclass(frozen=True)
class Junction:
    """A junction in the world: centre, orientation, arms present, lane geometry."""

    center_xy: tuple[float, float]
    rotation: float  # [rad] world heading of the junction frame's +x axis (multiple of pi/2)
    arms: tuple[int, ...]  # arms present (4 for a four-way junction, 3 for a three-way one)
    lane_width: float
    lanes: int
    half_size: float  # J

    @property
    def road_type(self) -> str:
        return "four-way junction" if len(self.arms) == 4 else "three-way junction"

    @property
    def road_half_width(self) -> float:
        return self.lanes * self.lane_width

    def lane_offset(self, lane: int) -> float:
        return (lane + 0.5) * self.lane_width

    def to_world(self, x: np.ndarray, y: np.ndarray, heading: np.ndarray | float = 0.0):
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        return (self.center_xy[0] + c * x - s * y, self.center_xy[1] + s * x + c * y, np.asarray(heading) + self.rotation)

    def to_local(self, x: np.ndarray, y: np.ndarray):
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        dx = np.asarray(x) - self.center_xy[0]
        dy = np.asarray(y) - self.center_xy[1]
        return c * dx + s * dy, -s * dx + c * dy

    def path(self, m: Maneuver, world: bool = True) -> ManeuverPath:
        """The path of a maneuver (world frame unless ``world=False``)."""
        segs, s_arc = _canonical_segments(m.direction, self.lane_offset(m.lane_in), self.lane_offset(m.lane_out),
                                          self.half_size)
        rot = m.arm_in * math.pi / 2 + math.pi  # canonical heading +x -> heading when arriving from arm_in
        if world:
            rot += self.rotation
        c, s = math.cos(rot), math.sin(rot)
        cx, cy = self.center_xy if world else (0.0, 0.0)
        placed = [Segment(cx + c * g.x0 - s * g.y0, cy + s * g.x0 + c * g.y0, g.heading0 + rot, g.length, g.curvature)
                  for g in segs]
        return ManeuverPath(Path(placed), m, s_arc[0], s_arc[1], APPROACH_M - self.half_size,
                            APPROACH_M - self.half_size + _inside_length(m.direction, self.lane_offset(m.lane_in),
                                                                         self.lane_offset(m.lane_out), self.half_size))

    def maneuvers(self) -> list[Maneuver]:
        """Every maneuver possible here (entry and exit arms present; turns from the outer/inner lanes)."""
        out = []
        last = self.lanes - 1
        for arm in self.arms:
            for direction in DIRECTIONS:
                if exit_arm(arm, direction) not in self.arms:
                    continue
                if direction == "straight":
                    lanes = [(i, i) for i in range(self.lanes)]
                elif direction == "left":
                    lanes = sorted({(0, 0), (0, last)})
                else:
                    lanes = sorted({(last, last), (last, 0)})
                out += [Maneuver(arm, direction, a, b) for a, b in lanes]
        return out


@dataclass(frozen=True)
class ManeuverPath:
    path: Path
    maneuver: Maneuver
    s_arc_start: float  # [m] where the turn begins (= s_arc_end for straight paths)
    s_arc_end: float
    s_entry: float  # [m] where the path enters the junction square
    s_exit: float  # [m] where it leaves it

    @property
    def turns(self) -> bool:
        return self.maneuver.direction != "straight"

    @property
    def radius(self) -> float:
        return (self.s_arc_end - self.s_arc_start) / (math.pi / 2) if self.turns else math.inf


def _canonical_segments(direction: str, o_in: float, o_out: float, J: float):
    """Segments for a vehicle arriving heading +x in lane y = -o_in (junction centre at the origin)."""
    D = APPROACH_M
    if direction == "straight":
        return [Segment(-D, -o_in, 0.0, 2 * D, 0.0)], (D, D)
    if direction == "left":  # exit heading +y in lane x = +o_out; arc centre on the left
        R = J + min(o_in, o_out)
        xa, yb = o_out - R, -o_in + R
        segs = [Segment(-D, -o_in, 0.0, xa + D, 0.0), Segment(xa, -o_in, 0.0, R * math.pi / 2, 1.0 / R),
                Segment(o_out, yb, math.pi / 2, D - yb, 0.0)]
    else:  # right: exit heading -y in lane x = -o_out; arc centre on the right
        R = J - max(o_in, o_out)
        xa, yb = -o_out - R, -o_in - R
        segs = [Segment(-D, -o_in, 0.0, xa + D, 0.0), Segment(xa, -o_in, 0.0, R * math.pi / 2, -1.0 / R),
                Segment(-o_out, yb, -math.pi / 2, D + yb, 0.0)]
    return segs, (xa + D, xa + D + R * math.pi / 2)


def _inside_length(direction: str, o_in: float, o_out: float, J: float) -> float:
    """Arc length from entering to leaving the junction square."""
    if direction == "straight":
        return 2 * J
    if direction == "left":
        R = J + min(o_in, o_out)
        xa, yb = o_out - R, -o_in + R
        return (xa + J) + R * math.pi / 2 + (J - yb)
    R = J - max(o_in, o_out)
    xa, yb = -o_out - R, -o_in - R
    return (xa + J) + R * math.pi / 2 + (yb + J)


# ----------------------------------------------------------------------------------------------
# Trajectory classes: which maneuver pairs conflict, grouped as DeepAccident's classes


@dataclass(frozen=True)
class Conflict:
    ego: Maneuver
    other: Maneuver
    s_ego: float  # [m] arc length on the ego path where the paths first meet
    s_other: float
    kind: str  # crossing / merge


def classify(road_arms: int, ego: Maneuver, other: Maneuver) -> str | None:
    """DeepAccident trajectory class of a maneuver pair, or None if it is not one of the six."""
    side = spawn_side(ego.arm_in, other.arm_in)
    dirs = {ego.direction, other.direction}
    if road_arms == 4:
        if dirs == {"straight"} and side in ("left", "right"):
            return "four_way_straight_straight"
        if dirs == {"straight", "left"}:
            return "four_way_straight_left_opposite" if side == "opposite" else "four_way_straight_left_side"
        if dirs == {"left", "right"} and side == "opposite":
            return "four_way_left_right_opposite"
        return None
    if (ego.direction == "straight") != (other.direction == "straight"):
        return "three_way_one_straight"
    if ego.direction != "straight" and other.direction != "straight":
        return "three_way_both_turn"
    return None


@functools.lru_cache(maxsize=16)
def conflicts(arms: tuple[int, ...], lane_width: float, lanes: int, half_size: float) -> dict[str, tuple[Conflict, ...]]:
    """All conflicting maneuver pairs of a junction, by trajectory class (junction frame, cached)."""
    junction = Junction((0.0, 0.0), 0.0, arms, lane_width, lanes, half_size)
    mans = junction.maneuvers()
    sampled = {}
    for m in mans:
        mp = junction.path(m, world=False)
        s = np.arange(mp.s_entry - 12.0, mp.s_exit + 25.0, 0.2)
        x, y, _ = mp.path.pose(s)
        sampled[m] = (s, np.stack([x, y], axis=1))
    out: dict[str, list[Conflict]] = {}
    for ego, other in itertools.product(mans, mans):
        if ego.arm_in == other.arm_in:
            continue
        cls = classify(len(arms), ego, other)
        if cls is None:
            continue
        se, pe = sampled[ego]
        so, po = sampled[other]
        d = np.linalg.norm(pe[:, None, :] - po[None, :, :], axis=-1)
        close = d.min(axis=1) < 0.3
        if not close.any():
            continue
        i = int(np.argmax(close))
        j = int(np.argmin(d[i]))
        kind = "merge" if ego.arm_out == other.arm_out else "crossing"
        out.setdefault(cls, []).append(Conflict(ego, other, float(se[i]), float(so[j]), kind))
    return {k: tuple(v) for k, v in out.items()}
