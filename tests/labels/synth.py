"""Synthetic Scenario objects built straight from arrays (for labeller tests, no files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ccot.data.deepaccident import finite_difference_velocity
from ccot.data.types import CAMERAS, ActorTracks, Calibration, EgoTrack, Scenario, ScenarioMeta, ScenarioRef


def make_scenario(
    ego_xy: np.ndarray,
    ego_yaw: np.ndarray,
    actors: list[dict],
    accident: bool = False,
    ego_size=(4.0, 2.0, 1.5),
    name: str = "Town03_type001_subtype0001_scenario00001",
) -> Scenario:
    """Actors: dicts with ``id``, ``xy`` (T, 2), ``yaw`` (T,), ``size`` (l, w, h), optional
    ``category`` (car), ``present`` (T,) bool."""
    t_count = ego_xy.shape[0]
    stype = "type1_subtype1_accident" if accident else "type1_subtype1_normal"
    ref = ScenarioRef(name, stype, Path("/nonexistent") / stype, "train")
    ego_v, _ = finite_difference_velocity(ego_xy, np.ones(t_count, dtype=bool))
    ego = EgoTrack(
        xyz=np.column_stack([ego_xy, np.zeros(t_count)]), yaw=np.asarray(ego_yaw, float), velocity=ego_v,
        speed=np.linalg.norm(ego_v, axis=1), size=np.array(ego_size, float), stored_velocity=ego_v,
    )
    n = len(actors)
    present = np.array([a.get("present", np.ones(t_count, bool)) for a in actors], bool).reshape(n, t_count)
    xy = np.array([a["xy"] for a in actors], float).reshape(n, t_count, 2)
    vel, _ = finite_difference_velocity(xy, present)
    ids = np.array([a["id"] for a in actors], dtype=np.int64)
    tracks = ActorTracks(
        ids=ids,
        categories=[a.get("category", "car") for a in actors],
        sizes=np.array([a["size"] for a in actors], float).reshape(n, 3),
        is_static=ids >= 20000,
        present=present,
        xyz=np.concatenate([np.where(present[..., None], xy, np.nan), np.zeros((n, t_count, 1))], axis=2),
        yaw=np.where(present, np.array([a["yaw"] for a in actors], float).reshape(n, t_count), np.nan),
        velocity=np.where(present[..., None], vel, np.nan),
        stored_velocity=vel,
        num_lidar_pts=np.zeros((n, t_count), np.int64),
        visible=present.copy(),
    )
    meta = ScenarioMeta(
        carla_preset="ClearNoon", weather="Clear", time_of_day="Noon",
        colliding_ids=(1, ids[0] if n else 2) if accident else None,
        colliding_classes=("car", "car") if accident else None,
        collision_intensity=100.0 if accident else None, collision_flag="same" if accident else None,
        impact_side="front" if accident else None, simulated_frames=t_count + 10,
        colliding_agents=("ego", "other") if accident else ("none", "none"),
        agent_ids={"ego": 1, "ego_behind": 3, "other": int(ids[0]) if n else 2, "other_behind": 4},
        road_type="four-way junction", spawn_side="left", ego_direction="straight", other_direction="straight",
        town="Town03", type_id=1, subtype_id=1, scenario_index=1,
    )
    eye = np.tile(np.eye(4), (t_count, 1, 1))
    calib = Calibration(eye, eye, {c: eye for c in CAMERAS}, {c: np.tile(np.eye(3), (t_count, 1, 1)) for c in CAMERAS})
    frames = np.arange(1, t_count + 1, dtype=np.int64)
    paths = {c: [Path(f"/img/{c}/{name}_{f:03d}.jpg") for f in frames] for c in CAMERAS}
    return Scenario(ref, "ego_vehicle", meta, frames, ego, tracks, calib, paths,
                    collision_frame=int(frames[-1]) if accident else None)


def straight(start_xy, velocity_xy, t_count: int, dt: float = 0.1) -> np.ndarray:
    """(T, 2) positions moving at constant velocity."""
    return np.asarray(start_xy, float) + np.arange(t_count)[:, None] * dt * np.asarray(velocity_xy, float)


def labeller_config(name: str = "rollout", *overrides: str):
    """The :class:`LabellerConfig` of ``configs/labeller/<name>.yaml`` (with ``labeller.*`` overrides)."""
    from ccot.config import compose
    from ccot.labels.labeller import LabellerConfig

    cfg = compose("build", ["data_root=x", "dataset=y", f"labeller={name}", *overrides])
    return LabellerConfig.from_cfg(cfg.labeller)
