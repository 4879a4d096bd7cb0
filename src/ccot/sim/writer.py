"""Write a planned pair in DeepAccident's on-disk format and return its ground truth.

Five agents as in the real dataset: the four vehicles (their own pose moves, their label files
start with a self row) and the infrastructure, a sensor pole fixed at a corner of the junction
(no self row, header ``0.0 0.0``, ``lidar_to_ego`` the identity, the pose and sensor height in
``ego_to_world``). Calibration pickles are written as numpy 1.x writes them
(:func:`ccot.data.calib.dumps_calibration`).

The only conversion between ccot's right-handed world and CARLA's left-handed one is
:func:`ccot.geometry.carla_to_right_handed` (its own inverse) and
:func:`ccot.geometry.velocity_carla_to_right_handed`; everything written is CARLA style.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ccot.data.calib import dumps_calibration
from ccot.data.types import AGENTS, CAMERAS, FIXED_RIG_AGENTS
from ccot.geometry import carla_to_right_handed, velocity_carla_to_right_handed, wrap_angle
from ccot.sim.config import SimConfig
from ccot.sim.render import AgentRenderer, Look
from ccot.sim.rig import NEAR_PLANE_M, Rig, lidar_height, pose_matrices
from ccot.sim.road import Junction
from ccot.sim.scenario import PairPlan, WorldTracks
from ccot.sim.truth import SimActors, SimAgentView, SimEgo, SimMeta, SimulatedScenario

AGENT_ROLES = {"ego_vehicle": "ego", "other_vehicle": "other",
               "ego_vehicle_behind": "ego_behind", "other_vehicle_behind": "other_behind"}
SELF_ID = -100
META_EXTRA_FRAMES = 10  # meta token 9 = saved frames + 10 (format reference section 5)
LIDAR_PTS_PER_SR = 12000.0  # returns per steradian-ish unit of a box face (a 32-beam roof LiDAR, rough)
POLE_OFFSET_M = 1.5  # the infrastructure pole stands this far beyond the junction square's corner, each way


def infrastructure_pose(junction: Junction) -> tuple[float, float, float]:
    """(x, y, heading) of the infrastructure pole, ccot's right-handed world: at the corner between
    arms 0 and 1 of the junction's own frame, facing the centre (deterministic, no draw)."""
    corner = junction.half_size + POLE_OFFSET_M
    x, y, heading = junction.to_world(np.array(corner), np.array(corner), -0.75 * math.pi)
    return float(x), float(y), float(wrap_angle(heading))


def scenario_type(subtype: int, accident: bool) -> str:
    return f"type1_subtype{subtype}_{'accident' if accident else 'normal'}"


def _f(x: float) -> str:
    """Floats as ``repr`` writes them (17 significant digits when needed), never numpy's repr."""
    return repr(float(x))


def build_meta(plan: PairPlan, twin: str) -> SimMeta:
    ids = {a.role: a for a in plan.actors}
    accident = twin == "accident"
    e, o = ids["ego"], ids["other"]
    return SimMeta(
        carla_preset=plan.weather + plan.time_of_day,
        weather=plan.weather,
        time_of_day=plan.time_of_day,
        colliding_ids=(e.actor_id, o.actor_id) if accident else None,
        colliding_classes=(e.category, o.category) if accident else None,
        collision_intensity=float(plan.collision_intensity) if accident else None,
        collision_flag="same" if accident else None,
        impact_side=plan.impact_side if accident else None,
        simulated_frames=plan.num_frames[twin] + META_EXTRA_FRAMES,
        colliding_agents=("ego", "other") if accident else ("none", "none"),
        agent_ids={r: ids[r].actor_id for r in ("ego", "ego_behind", "other", "other_behind")},
        road_type=plan.junction.road_type,
        spawn_side=plan.spawn_side,
        ego_direction=plan.conflict.ego.direction,
        other_direction=plan.conflict.other.direction,
        town=plan.town,
        type_id=1,
        subtype_id=plan.subtype_id,
        scenario_index=plan.scenario_index,
    )


def meta_text(meta: SimMeta) -> str:
    if meta.is_accident:
        (i1, i2), (c1, c2) = meta.colliding_ids, meta.colliding_classes  # type: ignore[misc]
        head = (f"{meta.carla_preset} {i1} {c1} {i2} {c2} {_f(meta.collision_intensity)} {meta.collision_flag} "
                f"{meta.impact_side} {meta.simulated_frames}")
    else:
        head = f"{meta.carla_preset} " + " ".join(["-1"] * 7) + f" {meta.simulated_frames}"
    ids = meta.agent_ids
    lines = [
        head,
        f" colliding agents: {meta.colliding_agents[0]} {meta.colliding_agents[1]}",
        f" agents id: {ids['ego']} {ids['ego_behind']} {ids['other']} {ids['other_behind']}",
        f" road_type: {meta.road_type}",
        f" another_vehicle_spawn_side: {meta.spawn_side}",
        f" ego_vehicle_direction: {meta.ego_direction}",
        f" other_vehicle_direction: {meta.other_direction}",
    ]
    return "\n".join(lines) + "\n"


class _AgentFrames:
    """One agent's per-frame quantities: poses, other actors in its LiDAR frame, flags.

    Args:
        world: every actor's ground truth.
        rig: the agent's sensor rig.
        cfg: simulator settings (ranges).
        agent_idx: the vehicle's index in ``world``, or None for the infrastructure rig.
        fixed_pose: (x, y, heading) of the infrastructure pole (right-handed world), when
            ``agent_idx`` is None; its ``ego_to_world`` is at the sensor height.
    """

    def __init__(self, world: WorldTracks, rig: Rig, cfg: SimConfig, agent_idx: int | None,
                 fixed_pose: tuple[float, float, float] | None = None):
        T = world.yaw.shape[1]
        self.T = T
        self.agent_idx = agent_idx
        if agent_idx is None:
            x, y, heading = fixed_pose  # type: ignore[misc]
            origin_rh = np.tile([x, y, rig.lidar_z], (T, 1))
            yaw_rh = np.full(T, heading)
            self.agent_velocity_lh = np.zeros((T, 2))
        else:
            origin_rh = world.xyz[agent_idx].copy()
            origin_rh[:, 2] = 0.0  # ego_to_world origin: on the road under the vehicle centre
            yaw_rh = world.yaw[agent_idx]
            self.agent_velocity_lh = velocity_carla_to_right_handed(world.velocity[agent_idx])
        self.origin_rh, self.yaw_rh = origin_rh, np.asarray(yaw_rh, dtype=np.float64)
        origin_lh, yaw_lh = carla_to_right_handed(origin_rh, yaw_rh)
        self.ego_to_world = pose_matrices(origin_lh[:, 0], origin_lh[:, 1], origin_lh[:, 2], yaw_lh)
        self.lidar_to_world = self.ego_to_world @ rig.lidar_to_ego
        self.world_to_lidar = np.linalg.inv(self.lidar_to_world)
        others = np.array([i for i in range(len(world.ids)) if i != agent_idx], dtype=np.int64)
        self.others = others
        centre_lh, oyaw_lh = carla_to_right_handed(world.xyz[others], world.yaw[others])  # (N, T, 3), (N, T)
        self.centre_lh, self.yaw_lh_world = centre_lh, oyaw_lh
        p = np.concatenate([centre_lh, np.ones(centre_lh.shape[:2] + (1,))], axis=-1)
        self.xyz_lidar = np.einsum("tij,ntj->nti", self.world_to_lidar, p)[..., :3]
        self.yaw_lidar = wrap_angle(oyaw_lh - yaw_lh[None, :])
        self.velocity_lh = velocity_carla_to_right_handed(world.velocity[others])
        sizes = world.sizes[others]
        dist_xy = np.hypot(self.xyz_lidar[..., 0], self.xyz_lidar[..., 1])
        self.present = dist_xy <= cfg.sensor_range_m
        # LiDAR returns: the box's face area seen from the sensor over distance squared.
        d3 = np.maximum(np.linalg.norm(self.xyz_lidar, axis=-1), 1.0)
        bearing = np.arctan2(self.xyz_lidar[..., 1], self.xyz_lidar[..., 0])
        rel = self.yaw_lidar - bearing
        area = sizes[:, None, 2] * (sizes[:, None, 0] * np.abs(np.sin(rel)) + sizes[:, None, 1] * np.abs(np.cos(rel)))
        pts = np.floor(LIDAR_PTS_PER_SR * area / d3**2).astype(np.int64)
        self.num_lidar_pts = np.where(self.present, np.minimum(pts, 20000), 0)
        in_image = np.zeros(self.present.shape, dtype=bool)
        for cam in CAMERAS:
            pc = np.einsum("ij,ntj->nti", rig.lidar_to_camera[cam], np.concatenate(
                [self.xyz_lidar, np.ones(self.xyz_lidar.shape[:2] + (1,))], axis=-1))[..., :3]
            pix = pc @ rig.intrinsic[cam].T
            with np.errstate(divide="ignore", invalid="ignore"):
                u, v = pix[..., 0] / pix[..., 2], pix[..., 1] / pix[..., 2]
            in_image |= (pc[..., 0] > NEAR_PLANE_M) & (u >= 0) & (u < rig.width) & (v >= 0) & (v < rig.height)
        self.visible = self.present & in_image & (d3 <= cfg.camera_visible_range_m) & (self.num_lidar_pts > 0)


def _label_text(world: WorldTracks, af: _AgentFrames, rig: Rig, t: int) -> str:
    vx, vy = af.agent_velocity_lh[t].tolist()
    lines = [f"{_f(vx)} {_f(vy)}"]
    a = af.agent_idx
    if a is not None:  # vehicles: the self row first; the infrastructure rig has no box
        length, width, h = world.sizes[a].tolist()
        lines.append(f"{world.categories[a]} 0.0 0.0 {_f(-rig.lidar_z + h / 2)} {_f(length)} {_f(width)} {_f(h)} 0.0 "
                     f"{_f(vx)} {_f(vy)} {SELF_ID} 0 False")
    rows = np.flatnonzero(af.present[:, t])
    order = rows[np.argsort(world.ids[af.others[rows]], kind="stable")]
    for n in order.tolist():
        i = int(af.others[n])
        x, y, z = af.xyz_lidar[n, t].tolist()
        sl, sw, sh = world.sizes[i].tolist()
        ovx, ovy = (0.0, 0.0) if world.is_static[i] else af.velocity_lh[n, t].tolist()
        lines.append(f"{world.categories[i]} {_f(x)} {_f(y)} {_f(z)} {_f(sl)} {_f(sw)} {_f(sh)} "
                     f"{_f(af.yaw_lidar[n, t])} {_f(ovx)} {_f(ovy)} {int(world.ids[i])} "
                     f"{int(af.num_lidar_pts[n, t])} {bool(af.visible[n, t])}")
    return "\n".join(lines) + "\n"


def _view_truth(world: WorldTracks, af: _AgentFrames, rig: Rig, agent: str) -> SimAgentView:
    a = af.agent_idx
    T = af.T
    if a is None:  # the infrastructure pole: fixed, no box, ego_to_world at the sensor height
        ego = SimEgo(actor_id=None, category=None, xyz=af.origin_rh.copy(), yaw=af.yaw_rh.copy(),
                     velocity=np.zeros((T, 2)), speed=np.zeros(T), accel=np.zeros(T), size=np.zeros(3),
                     lidar_height=rig.lidar_z)
    else:
        ego = SimEgo(actor_id=int(world.ids[a]), category=world.categories[a], xyz=af.origin_rh.copy(),
                     yaw=world.yaw[a].copy(), velocity=world.velocity[a].copy(), speed=world.speed[a].copy(),
                     accel=world.accel[a].copy(), size=world.sizes[a].copy(), lidar_height=rig.lidar_z)
    seen = np.flatnonzero(af.present.any(axis=1))
    seen = seen[np.argsort(world.ids[af.others[seen]], kind="stable")]
    idx = af.others[seen]
    velocity = world.velocity[idx].copy()
    velocity[world.is_static[idx]] = 0.0
    actors = SimActors(
        ids=world.ids[idx].copy(), categories=[world.categories[i] for i in idx], sizes=world.sizes[idx].copy(),
        is_static=world.is_static[idx].copy(), roles=[world.roles[i] for i in idx], present=af.present[seen].copy(),
        xyz=world.xyz[idx].copy(), yaw=world.yaw[idx].copy(), velocity=velocity, speed=np.linalg.norm(velocity, axis=-1),
        num_lidar_pts=af.num_lidar_pts[seen].copy(), visible=af.visible[seen].copy(),
    )
    return SimAgentView(agent=agent, ego=ego, actors=actors)


def agent_frames(world: WorldTracks, plan: PairPlan, agent: str, cfg: SimConfig) -> tuple[Rig, _AgentFrames]:
    """The rig and per-frame quantities of one agent of one recording."""
    if agent in FIXED_RIG_AGENTS:
        rig = Rig(cfg.image_width, cfg.image_height, cfg.infrastructure_height_m, fixed=True)
        return rig, _AgentFrames(world, rig, cfg, None, infrastructure_pose(plan.junction))
    a = world.index(AGENT_ROLES[agent])
    rig = Rig(cfg.image_width, cfg.image_height, lidar_height(cfg.lidar_height_m, float(world.sizes[a, 2])))
    return rig, _AgentFrames(world, rig, cfg, a)


def write_twin(plan: PairPlan, twin: str, root: Path, cfg: SimConfig, split: str) -> SimulatedScenario:
    """Write one scenario folder's files (meta, and per agent: labels, calibration, images)."""
    accident = twin == "accident"
    stype = scenario_type(plan.subtype_id, accident)
    type_dir = root / stype
    name = plan.name
    meta = build_meta(plan, twin)
    (type_dir / "meta").mkdir(parents=True, exist_ok=True)
    (type_dir / "meta" / f"{name}.txt").write_bytes(meta_text(meta).encode())
    world = plan.world(twin)
    T = plan.num_frames[twin]
    look = Look(plan.weather, plan.time_of_day)
    views: dict[str, SimAgentView] = {}
    for agent in cfg.agents:
        agent_no = AGENTS.index(agent)  # the image noise stream of an agent does not depend on which others are written
        rig, af = agent_frames(world, plan, agent, cfg)
        renderer = AgentRenderer(rig, plan.junction, look, cfg.jpeg_quality)
        agent_dir = type_dir / agent
        dirs = {k: agent_dir / k / name for k in ("label", "calib", *CAMERAS)}
        for d in dirs.values():
            d.mkdir(parents=True, exist_ok=True)
        sizes = world.sizes[af.others]
        for t in range(T):
            stem = f"{name}_{t + 1:03d}"
            (dirs["label"] / f"{stem}.txt").write_bytes(_label_text(world, af, rig, t).encode())
            calib = rig.calib_dict(af.ego_to_world[t])
            (dirs["calib"] / f"{stem}.pkl").write_bytes(dumps_calibration(calib))
            near = np.hypot(af.xyz_lidar[:, t, 0], af.xyz_lidar[:, t, 1]) <= cfg.render_range_m
            boxes = np.concatenate([af.centre_lh[near, t], sizes[near], af.yaw_lh_world[near, t, None]], axis=1)
            rng = np.random.default_rng([cfg.seed, plan.index, int(accident), agent_no, t])
            jpegs = renderer.render(af.lidar_to_world[t], boxes, world.ids[af.others[near]], rng)
            for cam, blob in zip(CAMERAS, jpegs, strict=True):
                (dirs[cam] / f"{stem}.jpg").write_bytes(blob)
        views[agent] = _view_truth(world, af, rig, agent)
    return SimulatedScenario(
        name=name, scenario_type=stype, type_dir=type_dir, split=split, meta=meta,
        trajectory_class=plan.trajectory_class, frames=np.arange(1, T + 1, dtype=np.int64),
        collision_frame=T if accident else None, agents=views, world=world, pair_index=plan.index,
    )


__all__ = ["AGENT_ROLES", "agent_frames", "build_meta", "infrastructure_pose", "meta_text", "scenario_type",
           "write_twin"]
