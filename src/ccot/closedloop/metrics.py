"""Closed-loop metrics: pure functions of an episode's trace, then the summary over scenarios.

Per scenario (over the controlled part of the episode, from ``episode.start_s`` to its end):

- **collision**: the first contact of the ego's box with any actor's box (the labeller's
  continuous contact test within each 0.1 s step, touching counts), its nuPlan collision type and whether it is the ego's fault: a stopped
  ego is never at fault; hitting a stopped actor is; an actor behind the ego's rear axle
  (``rear_angle_deg``) is a rear hit and not its fault; the ego's front edge in the actor's box is
  a front hit and its fault; any other (side) hit is its fault only where the ego straddles lanes
  or has left its lane (its box reaches past half a lane from its route's centre line).
- **NeuroNCAP-style score**: 5 without a collision, else ``4 max(0, 1 - v_i / v_ref)``, v_i the
  impact speed (the magnitude of the relative velocity at contact) and v_ref the expert's impact
  speed in the same scenario (its log replay); where the expert does not collide (normal twins)
  there is no reference and any collision scores 0.
- **min TTC** along the episode (nuPlan's constant-velocity projection of the boxes, ``ttc_horizon_s``
  look-ahead, 0.1 s steps; steps where the ego is stopped are not judged), and how many steps fall
  below ``ttc_threshold_s``.
- **progress**: distance along the ego's route (its scripted path) covered, relative to what the
  expert's script covers over the same planned episode.
- **comfort** with nuPlan's bounds, on Savitzky-Golay smoothed derivatives of the executed 10 Hz
  speed and yaw (nuPlan's own extraction): longitudinal and lateral acceleration, jerk, longitudinal
  jerk, yaw rate, yaw acceleration; the steps violating each bound.
- **time to first violation**: the earliest of the collision, the first TTC violation and the first
  comfort violation, in seconds after the policy took over.
- **unparseable answers**: replanning steps whose answer had no drivable trajectory (plan kept).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from ccot.closedloop.config import MetricsConfig
from ccot.closedloop.world import EpisodeTrace
from ccot.constants import DT_S
from ccot.geometry import first_contact, project_onto_paths, swept_contacts
from ccot.labels.ttc import TTCConfig, time_to_collision

COMFORT_KEYS = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_rate", "yaw_accel")


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def expert_impact(trace: EpisodeTrace) -> tuple[int | None, float | None]:
    """(frame, impact speed) of the expert's first contact over the planned episode, or (None, None).

    The expert replays the ego's script; the actors it meets are their scripts too (its followers
    react to a script they already follow). Contact is the world's own test: continuous within each
    step from the episode's start frame (:func:`ccot.geometry.swept_contacts`), the frame that of the
    step's end; of several actors the earliest touch, then the nearest at that frame.
    """
    k0, n = trace.start_frame, trace.script_ego_xy.shape[0]
    sl = slice(k0, n)
    ego = np.concatenate([trace.script_ego_xy[sl], trace.script_ego_yaw[sl, None],
                          np.broadcast_to(trace.ego_size[:2], (n - k0, 2))], axis=-1)  # (T+1, 5)
    act = np.concatenate([trace.script_actor_xy[:, sl], trace.script_actor_yaw[:, sl, None],
                          np.broadcast_to(trace.actor_sizes[:, None, :2], (len(trace.actor_ids), n - k0, 2))], axis=-1)
    hit, at = swept_contacts(ego[None], act)  # (N, T): the step ending at frame k0 + 1 + j
    steps = np.flatnonzero(hit.any(axis=0))
    if not steps.size:
        return None, None
    j = int(steps[0])
    a = first_contact(hit[:, j], at[:, j], act[:, j + 1, :2], ego[j + 1, :2])
    v = trace.script_ego_velocity[k0 + 1 + j] - trace.script_actor_velocity[a, k0 + 1 + j]
    return k0 + 1 + j, float(np.hypot(*v))


def ncap_score(collided: bool, impact_speed: float | None, reference_speed: float | None) -> float:
    """NeuroNCAP: 5 without collision, else 4 max(0, 1 - v_i / v_ref); 0 without a reference."""
    if not collided:
        return 5.0
    if not reference_speed or impact_speed is None:
        return 0.0
    return 4.0 * max(0.0, 1.0 - impact_speed / reference_speed)


def route_progress(points: np.ndarray, route: np.ndarray) -> np.ndarray:
    """(T,) arc length of points along the route polyline."""
    s, _, _ = project_onto_paths(points[None], route[None])
    return s[0]


def ttc_series(trace: EpisodeTrace, m: MetricsConfig) -> np.ndarray:
    """(T,) min TTC of the ego over the controlled frames (inf where none within the horizon or the ego is stopped)."""
    sl = slice(trace.start_frame, trace.last_frame + 1)
    ego_xy, ego_yaw, ego_v = trace.ego_xy[sl], trace.ego_yaw[sl], trace.ego_velocity[sl]
    a_xy = np.moveaxis(trace.actor_xy[:, sl], 0, 1)  # (T, N, 2)
    a_yaw = trace.actor_yaw[:, sl].T
    a_v = np.moveaxis(trace.actor_velocity[:, sl], 0, 1)
    cfg = TTCConfig(horizon_s=m.ttc_horizon_s, dt_s=DT_S, threshold_s=max(m.ttc_threshold_s, 1e-3))
    ttc = time_to_collision(ego_xy, ego_yaw, ego_v, trace.ego_size[:2], a_xy, a_yaw, a_v, trace.actor_sizes[:, :2], cfg)
    out = ttc.min(axis=1) if ttc.shape[1] else np.full(ego_xy.shape[0], np.inf)
    return np.where(trace.ego_speed[sl] <= m.stopped_speed_mps, np.inf, out)


def _savgol(y: np.ndarray, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    window = min(window, y.size)
    if window <= poly:
        return np.zeros_like(y) if deriv else y.copy()
    return savgol_filter(y, window_length=window, polyorder=poly, deriv=deriv, delta=DT_S)


def comfort_signals(speed: np.ndarray, yaw: np.ndarray, m: MetricsConfig) -> dict[str, np.ndarray]:
    """nuPlan's six comfort quantities from a 10 Hz speed and yaw series (Savitzky-Golay, nuPlan's orders)."""
    yaw = np.unwrap(yaw)
    yaw_rate = _savgol(yaw, m.derivative_window, 2, 1)
    lon = _savgol(_savgol(speed, 5, 2, 1), m.smooth_window, 2)
    lat = _savgol(speed * yaw_rate, m.smooth_window, 2)
    return {
        "lon_accel": lon,
        "lat_accel": lat,
        "jerk": _savgol(np.hypot(lon, lat), m.derivative_window, 2, 1),
        "lon_jerk": _savgol(lon, m.derivative_window, 2, 1),
        "yaw_rate": yaw_rate,
        "yaw_accel": _savgol(yaw, m.derivative_window, 3, 2),
    }


def comfort_violations(signals: dict[str, np.ndarray], m: MetricsConfig) -> dict[str, np.ndarray]:
    """Per quantity, (T,) steps outside nuPlan's bound."""
    c = m.comfort
    return {
        "lon_accel": (signals["lon_accel"] < c.min_lon_accel_mps2) | (signals["lon_accel"] > c.max_lon_accel_mps2),
        "lat_accel": np.abs(signals["lat_accel"]) > c.max_abs_lat_accel_mps2,
        "jerk": np.abs(signals["jerk"]) > c.max_abs_jerk_mps3,
        "lon_jerk": np.abs(signals["lon_jerk"]) > c.max_abs_lon_jerk_mps3,
        "yaw_rate": np.abs(signals["yaw_rate"]) > c.max_abs_yaw_rate_rps,
        "yaw_accel": np.abs(signals["yaw_accel"]) > c.max_abs_yaw_accel_rps2,
    }


def episode_metrics(trace: EpisodeTrace, m: MetricsConfig) -> dict[str, Any]:
    """One scenario's row of ``per_scenario.jsonl`` (module docstring)."""
    spec, k0, last = trace.spec, trace.start_frame, trace.last_frame
    col = trace.collision
    exp_frame, v_ref = expert_impact(trace)
    s_ego = route_progress(trace.ego_xy[[k0, last]], trace.route_xy)
    s_exp = route_progress(trace.script_ego_xy[[k0, trace.planned_frames - 1]], trace.route_xy)
    progress_m, expert_m = float(s_ego[1] - s_ego[0]), float(s_exp[1] - s_exp[0])
    ttc = ttc_series(trace, m)
    ttc_bad = ttc < m.ttc_threshold_s
    sl = slice(k0, last + 1)
    viol = comfort_violations(comfort_signals(trace.ego_speed[sl], trace.ego_yaw[sl], m), m)
    any_viol = np.logical_or.reduce(list(viol.values()))
    firsts = []
    if col is not None:
        firsts.append(((col.frame - k0) * DT_S, "collision"))
    if ttc_bad.any():
        firsts.append((float(np.argmax(ttc_bad)) * DT_S, "ttc"))
    if any_viol.any():
        firsts.append((float(np.argmax(any_viol)) * DT_S, "comfort:" + next(k for k in COMFORT_KEYS if viol[k][np.argmax(any_viol)])))
    first = min(firsts, key=lambda f: (f[0], f[1])) if firsts else None
    replans = [p for p in trace.plans if p.status != "replay"]
    bad = [p for p in replans if p.status == "unparseable"]
    return {
        "scenario": spec.key,
        "name": spec.name,
        "scenario_type": spec.scenario_type,
        "twin": spec.twin,
        "trajectory_class": spec.trajectory_class,
        "split": spec.split,
        "control_start_s": round(k0 * DT_S, 2),
        "planned_duration_s": round((trace.planned_frames - 1 - k0) * DT_S, 2),
        "driven_duration_s": round((last - k0) * DT_S, 2),
        "collision": col is not None,
        "collision_time_s": None if col is None else round((col.frame - k0) * DT_S, 2),
        "collision_actor_id": None if col is None else col.actor_id,
        "collision_actor_role": None if col is None else col.role,
        "collision_type": None if col is None else col.kind,
        "at_fault": None if col is None else col.at_fault,
        "impact_speed_mps": None if col is None else _r(col.impact_speed_mps),
        "expert_collision_time_s": None if exp_frame is None else round((exp_frame - k0) * DT_S, 2),
        "expert_impact_speed_mps": _r(v_ref),
        "ncap_score": round(ncap_score(col is not None, None if col is None else col.impact_speed_mps, v_ref), 4),
        "min_ttc_s": _r(float(ttc.min()) if ttc.size else None),
        "ttc_violation_steps": int(ttc_bad.sum()),
        "progress": _r(progress_m / expert_m) if expert_m > 1e-6 else None,
        "progress_m": _r(progress_m),
        "expert_progress_m": _r(expert_m),
        "comfort_violation_steps": {k: int(v.sum()) for k, v in viol.items()},
        "comfortable": not bool(any_viol.any()),
        "first_violation_s": None if first is None else round(first[0], 2),
        "first_violation_kind": None if first is None else first[1],
        "replans": len(replans),
        "unparseable": len(bad),
        "unparseable_frames": [p.frame + 1 for p in bad],
        "unparseable_reasons": sorted({str(p.reason) for p in bad})[:5],
        "reactive_actor_ids": sorted(trace.reactive),
        "max_speed_mps": _r(float(trace.ego_speed[sl].max())),
    }


# ----------------------------------------------------------------------------------------------
# Summary


def _mean(values: Sequence[float | None]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return round(float(np.mean(vals)), 4) if vals else None


def group_stats(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary figures of a group of scenarios (rates are shares of the group's scenarios)."""
    n = len(rows)
    if not n:
        return {"n": 0}
    replans = sum(r["replans"] for r in rows)
    unparseable = sum(r["unparseable"] for r in rows)
    firsts = [r["first_violation_s"] for r in rows if r["first_violation_s"] is not None]
    return {
        "n": n,
        "collision_rate": round(sum(r["collision"] for r in rows) / n, 4),
        "at_fault_collision_rate": round(sum(bool(r["at_fault"]) for r in rows) / n, 4),
        "ncap_score": _mean([r["ncap_score"] for r in rows]),
        "progress": _mean([r["progress"] for r in rows]),
        "mean_impact_speed_mps": _mean([r["impact_speed_mps"] for r in rows]),
        "ttc_violation_rate": round(sum(r["ttc_violation_steps"] > 0 for r in rows) / n, 4),
        "median_min_ttc_s": (round(float(np.median([r["min_ttc_s"] for r in rows if r["min_ttc_s"] is not None])), 4)
                             if any(r["min_ttc_s"] is not None for r in rows) else None),
        "comfort_violation_rate": round(sum(not r["comfortable"] for r in rows) / n, 4),
        "mean_time_to_first_violation_s": _mean(firsts),
        "no_violation_rate": round(sum(r["first_violation_s"] is None for r in rows) / n, 4),
        "replans": replans,
        "unparseable": unparseable,
        "unparseable_rate": round(unparseable / replans, 4) if replans else None,
    }


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Groups by twin (accident / normal / all) and by trajectory class (each split by twin)."""
    by_twin: dict[str, list] = defaultdict(list)
    by_class: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by_twin[r["twin"]].append(r)
        by_class[r["trajectory_class"]][r["twin"]].append(r)
        by_class[r["trajectory_class"]]["all"].append(r)
    return {
        "groups": {"accident": group_stats(by_twin["accident"]), "normal": group_stats(by_twin["normal"]),
                   "all": group_stats(list(rows))},
        "by_trajectory_class": {c: {t: group_stats(v[t]) for t in ("accident", "normal", "all")}
                                for c, v in sorted(by_class.items())},
    }


__all__ = ["COMFORT_KEYS", "comfort_signals", "comfort_violations", "episode_metrics", "expert_impact", "group_stats",
           "ncap_score", "route_progress", "summarize", "ttc_series"]
