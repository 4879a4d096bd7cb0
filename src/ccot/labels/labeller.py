"""The C-CoT labeller: one window of a scenario -> its five-stage target and every number behind it.

Pure functions over :class:`ccot.data.types.Scenario`. The target (``full`` variant) follows the
paper's section III-D; ``labels`` keeps each TTC, rollout and threshold so any target can be
re-derived or audited. All positions in the outputs are in the ego frame at the analysis time t.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ccot.data.types import CLASSES, DT_S, Scenario
from ccot.geometry import to_local_frame, wrap_angle
from ccot.labels.schema import LEAF_ORDER, NUM_WAYPOINTS, WAYPOINT_DT_S
from ccot.labels.tree import TreeConfig, follow_path, leaf_speeds_and_distances, select_leaf
from ccot.labels.ttc import TTCConfig, min_ttc, time_to_collision
from ccot.labels.windows import FutureStates, WindowConfig, future_states

LABELLER_VERSION = "1.0"
WEATHER_NAMES = {
    "Clear": "clear",
    "Cloudy": "cloudy",
    "Wet": "wet",
    "WetCloudy": "wet and cloudy",
    "SoftRain": "light rain",
    "MidRain": "rain",
    "HardRain": "heavy rain",
}


@dataclass(frozen=True)
class LabellerConfig:
    window: WindowConfig = field(default_factory=WindowConfig)
    ttc: TTCConfig = field(default_factory=TTCConfig)
    tree: TreeConfig = field(default_factory=TreeConfig)
    pre_impact_s: float = 3.0  # [s] frames this close before an accident's collision frame are Unsafe
    ttc_classes: tuple[str, ...] = CLASSES  # actor classes counted for TTC (static props included)
    stationary_speed_mps: float = 0.5  # [m/s] below this an actor is "stationary"
    stopping_speed_mps: float = 1.0  # [m/s] ends its recorded future below this (from above): "stopping"
    turn_angle_rad: float = 0.5  # [rad] heading change over the future that counts as a turn (~29 deg)

    @classmethod
    def from_cfg(cls, cfg) -> LabellerConfig:
        return cls(
            window=WindowConfig.from_cfg(cfg.window),
            ttc=TTCConfig.from_cfg(cfg.ttc),
            tree=TreeConfig.from_cfg(cfg.tree),
            pre_impact_s=float(cfg.pre_impact_s),
            ttc_classes=tuple(cfg.ttc_classes),
            stationary_speed_mps=float(cfg.stationary_speed_mps),
            stopping_speed_mps=float(cfg.stopping_speed_mps),
            turn_angle_rad=float(cfg.turn_angle_rad),
        )

    def prompt_params(self) -> dict[str, float]:
        """Numbers the task prompts quote."""
        return {
            "ttc_threshold": self.ttc.threshold_s,
            "horizon": self.window.future_s,
            "short_s": self.tree.short_term_s,
            "accel": abs(self.tree.accel_mps2["acc"]),
        }


def _r(x: float, nd: int = 4) -> float | None:
    """Round for JSON; None for inf/NaN."""
    return round(float(x), nd) if np.isfinite(x) else None


def relative_position(local_xy: np.ndarray) -> str:
    """One of 8 sectors (45 deg each, centred on front) by bearing in the ego frame."""
    bearing = np.degrees(np.arctan2(local_xy[1], local_xy[0]))
    names = ("front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right")
    return names[int(np.floor((bearing + 22.5) % 360 / 45.0)) % 8]


def actor_behavior(fut: FutureStates, n: int, is_static: bool, cfg: LabellerConfig) -> str:
    """Likely behaviour of actor ``n`` from its recorded future (not the extrapolated part)."""
    if is_static:
        return "stationary"
    recorded = ~fut.actor_extrapolated[n]
    speeds = np.linalg.norm(fut.actor_velocity[n][recorded], axis=-1)
    if speeds.max() < cfg.stationary_speed_mps:
        return "stationary"
    last = int(np.flatnonzero(recorded)[-1])
    turn = float(wrap_angle(fut.actor_yaw[n, last] - fut.actor_yaw[n, 0]))
    if turn > cfg.turn_angle_rad:
        return "turning left"
    if turn < -cfg.turn_angle_rad:
        return "turning right"
    if speeds[-1] < cfg.stopping_speed_mps <= speeds[0]:
        return "stopping"
    return "going straight"


def label_window(scenario: Scenario, index: int, cfg: LabellerConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Target (``full`` variant, as a dict) and labels for the window ending at frame ``index``."""
    fut = future_states(scenario, index, cfg.window)
    k_max = cfg.window.frames(cfg.window.future_s)
    times = np.arange(k_max + 1) * DT_S
    acts = scenario.actors
    counted = np.array([acts.categories[i] in cfg.ttc_classes for i in fut.actor_index], dtype=bool)
    ai = fut.actor_index[counted]
    a_xy, a_yaw, a_v = fut.actor_xy[counted], fut.actor_yaw[counted], fut.actor_velocity[counted]
    a_size = acts.sizes[ai, :2] if ai.size else np.zeros((0, 2))
    ego_size = scenario.ego.size[:2]
    origin, heading = fut.ego_xy[0], float(fut.ego_yaw[0])

    # --- Stage 3: current risk (TTC at t) ------------------------------------------------------
    ttc_now = time_to_collision(fut.ego_xy[:1], fut.ego_yaw[:1], fut.ego_velocity[:1], ego_size,
                                a_xy[:, :1].transpose(1, 0, 2), a_yaw[:, :1].T, a_v[:, :1].transpose(1, 0, 2),
                                a_size, cfg.ttc)[0]
    current_min = float(min_ttc(ttc_now[None])[0])
    frame = int(scenario.frames[index])
    pre_impact = scenario.collision_frame is not None and (
        scenario.collision_frame - frame <= cfg.window.frames(cfg.pre_impact_s)
    )
    unsafe_now = current_min < cfg.ttc.threshold_s or pre_impact

    # --- Stage 4: leaves and the expert, TTC along each rollout ------------------------------
    v0 = float(np.linalg.norm(fut.ego_velocity[0]))
    speed, dist = leaf_speeds_and_distances(v0, times, cfg.tree)  # (9, K+1)
    leaf_xy, leaf_yaw = follow_path(fut.path_xy, fut.path_yaw, dist)  # (9, K+1, 2), (9, K+1)
    leaf_v = speed[..., None] * np.stack([np.cos(leaf_yaw), np.sin(leaf_yaw)], axis=-1)
    steps = np.arange(cfg.tree.first_ttc_step, k_max + 1)
    roll_xy = np.concatenate([leaf_xy[:, steps], fut.ego_xy[None, steps]]).reshape(-1, 2)  # (10*S, 2)
    roll_yaw = np.concatenate([leaf_yaw[:, steps], fut.ego_yaw[None, steps]]).reshape(-1)
    roll_v = np.concatenate([leaf_v[:, steps], fut.ego_velocity[None, steps]]).reshape(-1, 2)
    rep = len(LEAF_ORDER) + 1
    ttc_roll = time_to_collision(
        roll_xy, roll_yaw, roll_v, ego_size,
        np.tile(a_xy[:, steps].transpose(1, 0, 2), (rep, 1, 1)),
        np.tile(a_yaw[:, steps].T, (rep, 1)),
        np.tile(a_v[:, steps].transpose(1, 0, 2), (rep, 1, 1)),
        a_size, cfg.ttc,
    )  # (10*S, N)
    per_step = min_ttc(ttc_roll).reshape(rep, steps.size)
    rollout_min = per_step.min(axis=1)  # (10,) leaves then the expert
    leaf_min, expert_min = rollout_min[:-1], float(rollout_min[-1])
    leaf_safe = leaf_min >= cfg.ttc.threshold_s
    expert_safe = expert_min >= cfg.ttc.threshold_s

    wp = (np.arange(1, NUM_WAYPOINTS + 1) * cfg.window.frames(WAYPOINT_DT_S)).astype(int)
    leaf_wp, leaf_wp_yaw = to_local_frame(leaf_xy[:, wp], leaf_yaw[:, wp], origin, heading)
    expert_wp, _ = to_local_frame(fut.ego_xy[wp], fut.ego_yaw[wp], origin, heading)
    mean_l2 = np.linalg.norm(leaf_wp - expert_wp[None], axis=-1).mean(axis=1)
    chosen = select_leaf(leaf_min, leaf_safe, mean_l2, cfg.tree)
    target_traj = expert_wp if expert_safe else leaf_wp[chosen]

    # --- Stage 2: critical object -----------------------------------------------------------
    local_now, _ = to_local_frame(a_xy[:, 0], a_yaw[:, 0], origin, heading) if ai.size else (np.zeros((0, 2)), None)
    dist_now = np.linalg.norm(local_now, axis=-1)
    critical: int | None = None  # index into the counted actors
    reason = None
    if pre_impact and scenario.meta.colliding_ids is not None:
        own_id = scenario.meta.agent_ids.get(_ROLE_OF_AGENT.get(scenario.agent, ""), None)
        partners = [i for i in scenario.meta.colliding_ids if i != own_id]
        hits = [int(np.flatnonzero(acts.ids[ai] == p)[0]) for p in partners if np.any(acts.ids[ai] == p)]
        if hits:
            critical, reason = hits[0], "pre_impact_partner"
    if critical is None and ai.size:
        if np.isfinite(ttc_now).any():
            order = np.lexsort((dist_now, ttc_now))
            critical, reason = int(order[0]), "min_ttc"
        else:
            critical, reason = int(np.argmin(dist_now)), "nearest"
    critical_objects = []
    if critical is not None:
        n_all = int(np.flatnonzero(counted)[critical])
        critical_objects.append({
            "id": int(acts.ids[ai[critical]]),
            "category": acts.categories[ai[critical]],
            "position": relative_position(local_now[critical]),
            "distance_m": round(float(dist_now[critical]), 2),
            "behavior": actor_behavior(fut, n_all, bool(acts.is_static[ai[critical]]), cfg),
        })

    meta = scenario.meta
    leaves_target = [
        {"short": s, "long": lo, "outcome": "Safe" if leaf_safe[j] else "Unsafe", "min_ttc_s": _r(leaf_min[j], 2)}
        for j, (s, lo) in enumerate(LEAF_ORDER)
    ]
    target = {
        "scene_description": {
            "weather": WEATHER_NAMES.get(meta.weather, meta.weather.lower()),
            "time_of_day": meta.time_of_day.lower(),
            "road_layout": meta.road_type,
        },
        "critical_objects": critical_objects,
        "risk_estimation": {"level": "Unsafe" if unsafe_now else "Safe", "min_ttc_s": _r(current_min, 2)},
        "counterfactual_reasoning": leaves_target,
        "action_planning": {
            "meta_action": {"short": LEAF_ORDER[chosen][0], "long": LEAF_ORDER[chosen][1]},
            "trajectory": [[round(float(x), 2), round(float(y), 2)] for x, y in target_traj],
        },
    }

    # --- labels: every number behind the target --------------------------------------------
    all_local, all_yaw = to_local_frame(fut.actor_xy[:, wp], fut.actor_yaw[:, wp], origin, heading)
    hist = cfg.window.frames(cfg.window.history_s)
    ego_hist, _ = to_local_frame(scenario.ego.xyz[index - hist: index + 1, :2], scenario.ego.yaw[index - hist: index + 1],
                                 origin, heading)
    labels = {
        "labeller_version": LABELLER_VERSION,
        "prompt_params": cfg.prompt_params(),
        "dt_s": DT_S,
        "ttc_horizon_s": cfg.ttc.horizon_s,
        "ttc_threshold_s": cfg.ttc.threshold_s,
        "v_max_mps": cfg.tree.v_max_mps,
        "accel_mps2": dict(cfg.tree.accel_mps2),
        "short_term_s": cfg.tree.short_term_s,
        "waypoint_times_s": [round(float(k * DT_S), 2) for k in wp],
        "collision_frame": scenario.collision_frame,
        "pre_impact": bool(pre_impact),
        "ego_speed_mps": _r(v0),
        "ego_size_m": [round(float(v), 4) for v in scenario.ego.size],
        "ego_history": [[_r(x), _r(y)] for x, y in ego_hist],
        "current_min_ttc_s": _r(current_min),
        "actor_ttc": [
            {"id": int(acts.ids[ai[j]]), "category": acts.categories[ai[j]], "ttc_s": _r(ttc_now[j]),
             "distance_m": _r(dist_now[j])}
            for j in range(ai.size)
        ],
        "critical_object": None if critical is None else {"id": critical_objects[0]["id"], "reason": reason},
        "expert_future": [[_r(x), _r(y)] for x, y in expert_wp],
        "expert_min_ttc_s": _r(expert_min),
        "expert_safe": bool(expert_safe),
        "leaves": [
            {"short": s, "long": lo, "min_ttc_s": _r(leaf_min[j]), "safe": bool(leaf_safe[j]),
             "waypoints": [[_r(x), _r(y)] for x, y in leaf_wp[j]],
             "headings": [_r(h) for h in leaf_wp_yaw[j]],
             "mean_l2_to_expert_m": _r(mean_l2[j])}
            for j, (s, lo) in enumerate(LEAF_ORDER)
        ],
        "selected_leaf": {"short": LEAF_ORDER[chosen][0], "long": LEAF_ORDER[chosen][1]},
        "target_source": "expert" if expert_safe else "leaf",
        "future_steps_recorded": fut.ego_recorded_steps,
        "future_steps_extrapolated": k_max - fut.ego_recorded_steps,
        "actors_future": [
            {"id": int(acts.ids[i]), "category": acts.categories[i], "is_static": bool(acts.is_static[i]),
             "size_m": [round(float(acts.sizes[i, 0]), 4), round(float(acts.sizes[i, 1]), 4)],
             "poses": [[_r(x), _r(y), _r(h)] for (x, y), h in zip(all_local[n], all_yaw[n], strict=True)],
             "extrapolated": [bool(e) for e in fut.actor_extrapolated[n, wp]]}
            for n, i in enumerate(fut.actor_index)
        ],
    }
    return target, labels


_ROLE_OF_AGENT = {
    "ego_vehicle": "ego",
    "ego_vehicle_behind": "ego_behind",
    "other_vehicle": "other",
    "other_vehicle_behind": "other_behind",
}
