"""Pure per-sample metric functions: L2 in both conventions, oriented-box collisions, field matching.

Conventions (docs/evaluation.md): waypoints at 0.5 ... 3.0 s in the ego frame at t. ``avg`` L2@T is
the mean Euclidean error over the waypoints with time <= T (ST-P3 / VAD / OmniDrive), ``at`` L2@T
the error of the waypoint at exactly T (UniAD). Collisions place the ego footprint at each predicted
waypoint, heading from consecutive waypoints, and test it against every counted actor's box at the
same time with :func:`ccot.geometry.boxes_overlap` (touching counts).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ccot.geometry import boxes_overlap

WAYPOINT_TIMES_S = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
DEFAULT_EGO_LW = (3.99, 1.85)
MIN_HEADING_STEP_M = 0.5


def time_mask(times: Sequence[float], horizon_s: float) -> np.ndarray:
    return np.asarray(times, dtype=np.float64) <= horizon_s + 1e-6


def _time_index(times: Sequence[float], horizon_s: float) -> int:
    hits = np.flatnonzero(np.abs(np.asarray(times, dtype=np.float64) - horizon_s) < 1e-6)
    if not hits.size:
        raise ValueError(f"no waypoint at exactly {horizon_s} s among {list(times)}")
    return int(hits[0])


def l2_per_waypoint(pred: Sequence[Sequence[float]], truth: Sequence[Sequence[float]]) -> np.ndarray:
    """Euclidean error of each waypoint, metres: shape (K,)."""
    p = np.asarray(pred, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    if p.shape != t.shape:
        raise ValueError(f"prediction {p.shape} and truth {t.shape} trajectories differ in shape")
    return np.linalg.norm(p - t, axis=-1)


def l2_at_horizon(errors: Sequence[float], horizon_s: float, convention: str = "avg",
                  times: Sequence[float] = WAYPOINT_TIMES_S) -> float:
    """L2@T from per-waypoint errors: ``avg`` = mean over times <= T, ``at`` = the error at T."""
    e = np.asarray(errors, dtype=np.float64)
    if convention == "avg":
        mask = time_mask(times, horizon_s)
        if not mask.any():
            raise ValueError(f"no waypoint at or before {horizon_s} s")
        return float(e[mask].mean())
    if convention == "at":
        return float(e[_time_index(times, horizon_s)])
    raise ValueError(f"unknown L2 convention {convention!r}; expected 'avg' or 'at'")


def waypoint_headings(waypoints: Sequence[Sequence[float]], min_step_m: float = MIN_HEADING_STEP_M,
                      initial_heading: float = 0.0) -> np.ndarray:
    """Heading (rad) at each waypoint from the step that reaches it.

    The first step runs from the origin (0, 0) to the first waypoint. A step shorter than
    ``min_step_m`` keeps the previous heading (``initial_heading`` before any step).
    """
    pts = np.vstack([[0.0, 0.0], np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)])
    headings = np.empty(len(pts) - 1)
    prev = float(initial_heading)
    for k in range(1, len(pts)):
        d = pts[k] - pts[k - 1]
        if np.hypot(d[0], d[1]) >= min_step_m:
            prev = float(np.arctan2(d[1], d[0]))
        headings[k - 1] = prev
    return headings


def ego_boxes(waypoints: Sequence[Sequence[float]], ego_lw: Sequence[float] = DEFAULT_EGO_LW,
              min_step_m: float = MIN_HEADING_STEP_M) -> np.ndarray:
    """(K, 5) ego footprints (x, y, yaw, l, w) at the waypoints."""
    pts = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    yaw = waypoint_headings(pts, min_step_m)
    lw = np.broadcast_to(np.asarray(ego_lw[:2], dtype=np.float64), (len(pts), 2))
    return np.column_stack([pts, yaw, lw])


def counted_actors(actors_future: Sequence[dict[str, Any]], classes: str = "vehicles",
                   vehicle_classes: Sequence[str] = ("car", "van", "truck", "cyclist", "motorcycle"),
                   include_static: bool = True) -> list[dict[str, Any]]:
    """The actors a collision check counts: ``vehicles`` (default) or ``all`` classes."""
    if classes not in ("vehicles", "all"):
        raise ValueError(f"collision classes must be 'vehicles' or 'all', got {classes!r}")
    out = []
    for a in actors_future or ():
        if classes == "vehicles" and a.get("category") not in vehicle_classes:
            continue
        if not include_static and a.get("is_static"):
            continue
        out.append(a)
    return out


def actor_boxes(actors: Sequence[dict[str, Any]], num_steps: int) -> np.ndarray:
    """(N, K, 5) actor boxes from ``labels.actors_future`` poses (NaN where a pose is missing)."""
    boxes = np.full((len(actors), num_steps, 5), np.nan)
    for i, a in enumerate(actors):
        poses = np.asarray(a.get("poses") or [], dtype=np.float64).reshape(-1, 3)[:num_steps]
        size = np.asarray(a.get("size_m") or [np.nan, np.nan], dtype=np.float64)[:2]
        boxes[i, : len(poses), :3] = poses
        boxes[i, :, 3:] = size
    return boxes


def collision_steps(waypoints: Sequence[Sequence[float]], actors: Sequence[dict[str, Any]],
                    ego_lw: Sequence[float] = DEFAULT_EGO_LW,
                    min_step_m: float = MIN_HEADING_STEP_M) -> tuple[np.ndarray, list[list[Any]]]:
    """Per-step collision flags (K,) of an ego trajectory, and the actor ids hit at each step."""
    ego = ego_boxes(waypoints, ego_lw, min_step_m)
    k = len(ego)
    if not actors:
        return np.zeros(k, dtype=bool), [[] for _ in range(k)]
    boxes = actor_boxes(actors, k)  # (N, K, 5)
    hit = boxes_overlap(ego[None, :, :], boxes)  # (N, K)
    ids = [[actors[i].get("id") for i in np.flatnonzero(hit[:, s])] for s in range(k)]
    return hit.any(axis=0), ids


def collision_aggregates(steps: Sequence[bool], horizon_s: float,
                         times: Sequence[float] = WAYPOINT_TIMES_S) -> dict[str, float]:
    """The three aggregations at T of per-step flags: ``any`` (OmniDrive), ``step`` (UniAD:
    the step at exactly T), ``mean`` (VAD / ST-P3: fraction of steps <= T)."""
    s = np.asarray(steps, dtype=bool)
    mask = time_mask(times, horizon_s)
    return {
        "any": float(s[mask].any()),
        "step": float(s[_time_index(times, horizon_s)]),
        "mean": float(s[mask].mean()),
    }


def distance_correct(pred: float | None, truth: float | None, abs_tol_m: float = 2.0, rel_tol: float = 0.15) -> bool:
    """Distance within max(abs_tol_m, rel_tol x truth) of the truth."""
    if pred is None or truth is None:
        return False
    return abs(float(pred) - float(truth)) <= max(abs_tol_m, rel_tol * abs(float(truth))) + 1e-9
