"""The closed-loop world: B simulated scenarios stepped in lockstep at 10 Hz.

Each scenario is one twin of a :class:`ccot.sim.PairPlan`. Before ``episode.start_s`` every actor,
the ego included, replays its script (the recording). From then on:

- the **ego** follows the policy: its plans are tracked by the kinematic bicycle model of
  :mod:`ccot.closedloop.controller` (``policy=expert`` instead replays the ego's script exactly);
- the **accident partner** (role ``other``) keeps its scripted motion, so the crash happens unless
  the ego avoids it; static props stay where they are;
- every other vehicle replays its script, except, with ``agents=reactive``, the ego's
  **followers**: a vehicle found behind the ego in its lane at a replanning step (the labeller's
  follower rule, :func:`ccot.labels.rollout.find_followers`, on its scripted path over the
  horizon) drives from then on by the labeller's IDM (:func:`ccot.idm.follow_leaders`) along its
  own scripted path, its desired speed its scripted speed, the ego its leader wherever the ego
  lies on that path (within the follower rule's lateral and heading tolerances). With
  ``agents=log_replay`` nobody reacts.

After each step the ego's box is tested against every actor's box throughout the step (the
labeller's continuous contact test, :func:`ccot.geometry.swept_contacts`, touching counts: a fast
ego cannot pass through an actor between two frames); the first contact is classified by nuPlan's
at-fault rule (at the frame's poses, or at the first touch when the boxes are apart again by the
frame) and, with ``episode.stop_at_collision``, ends that scenario's episode.

Frames are 0-based indices into the recording's 10 Hz timeline (frame ``k`` is file frame
``k + 1``). Arrays are padded over scenarios (NaN actors) and span the episode plus the labeller's
horizon, so a replanning step's ground-truth future is always at hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ccot.closedloop.config import ClosedLoopConfig, whole_frames
from ccot.closedloop.controller import (
    BicycleState,
    bicycle_step,
    centre_of,
    centre_velocity,
    constant_velocity_waypoints,
    make_plans,
    track,
)
from ccot.closedloop.scenarios import ScenarioSpec
from ccot.constants import DT_S, HORIZON_S, NUM_WAYPOINTS, WAYPOINT_DT_S
from ccot.data.types import VEHICLE_CLASSES
from ccot.geometry import (
    boxes_overlap,
    first_contact,
    follow_paths,
    project_onto_paths,
    swept_contacts,
    to_local_frame,
    wrap_angle,
)
from ccot.idm import IDMParams, follow_leaders
from ccot.labels.labeller import LabellerConfig
from ccot.labels.rollout import FollowerRule, find_followers

FloatArray = npt.NDArray[np.float64]
POLYLINE_STEP_M = 0.25  # [m] spacing of the sampled paths (chord error on a 4.75 m radius: 2 mm)
POLYLINE_BEHIND_M = 30.0  # [m] path sampled this far behind the first scripted position
POLYLINE_AHEAD_M = 120.0  # [m] and this far beyond the last one (the labeller's leaves reach ~50 m in 3 s)
PARTNER_ROLE = "other"
EGO_ROLE = "ego"


@dataclass
class Collision:
    frame: int  # frame index of the first contact
    actor: int  # index into the scenario's actors
    actor_id: int
    role: str
    kind: str  # stopped_ego | stopped_track | active_rear | active_front | active_lateral
    at_fault: bool
    impact_speed_mps: float  # |ego velocity - actor velocity| at the contact (NeuroNCAP's v_i)
    lateral_offset_m: float  # ego centre's offset from its route at the contact


@dataclass
class PlanEntry:
    """One replanning step of one scenario."""

    frame: int
    status: str  # ok | unparseable | replay
    reason: str | None
    waypoints_world: FloatArray  # (6, 2) the plan in force after this step (box-centre positions)


@dataclass
class EpisodeTrace:
    """Everything one scenario's episode produced (world frame), for the metrics and the animation."""

    spec: ScenarioSpec
    start_frame: int
    last_frame: int  # the last simulated frame (a collision's frame when it ended the episode)
    planned_frames: int  # the episode's length had nothing ended it early
    ego_xy: FloatArray  # (F, 2) box centre, frames 0 ... last_frame
    ego_yaw: FloatArray  # (F,)
    ego_speed: FloatArray  # (F,) [m/s] speed of the box centre
    ego_velocity: FloatArray  # (F, 2)
    ego_size: FloatArray  # (3,) l, w, h
    actor_ids: npt.NDArray[np.int64]  # (N,)
    actor_roles: list[str]
    actor_categories: list[str]
    actor_sizes: FloatArray  # (N, 3)
    actor_static: npt.NDArray[np.bool_]  # (N,)
    actor_xy: FloatArray  # (N, F, 2)
    actor_yaw: FloatArray  # (N, F)
    actor_velocity: FloatArray  # (N, F, 2)
    route_xy: FloatArray  # (M, 2) the ego's route (its scripted path), sampled
    script_ego_xy: FloatArray  # (P, 2) the ego's script over the planned episode (frames 0 ... planned - 1)
    script_actor_xy: FloatArray  # (N, P, 2) every actor's script over it
    script_actor_yaw: FloatArray  # (N, P)
    script_actor_velocity: FloatArray  # (N, P, 2)
    script_ego_yaw: FloatArray  # (P,)
    script_ego_velocity: FloatArray  # (P, 2)
    lane_width_m: float
    collision: Collision | None
    plans: list[PlanEntry] = field(default_factory=list)
    reactive: dict[int, int] = field(default_factory=dict)  # actor id -> frame it started to react

    @property
    def unparseable(self) -> int:
        return sum(p.status == "unparseable" for p in self.plans)


def episode_frames(spec: ScenarioSpec, cfg: ClosedLoopConfig) -> int:
    """Frames of a scenario's episode: the recording, plus ``*_extra_s`` after it."""
    extra = cfg.episode.accident_extra_s if spec.is_accident else cfg.episode.normal_extra_s
    return spec.recorded_frames + whole_frames(extra, "episode extra time")


def _sample_path(path, s_lo: float, s_hi: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(xy (M, 2), yaw (M,), s (M,)) of a road path every POLYLINE_STEP_M between two arc lengths."""
    s = np.arange(s_lo, s_hi + POLYLINE_STEP_M, POLYLINE_STEP_M)
    x, y, h = path.pose(s)
    return np.stack([x, y], axis=-1), np.asarray(h, dtype=np.float64), s


def _polyline_arc(xy: FloatArray) -> FloatArray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])


@dataclass
class _Script:
    """One scenario's scripted motion over ``T`` frames (ego separate from the other actors)."""

    ego_xy: FloatArray
    ego_yaw: FloatArray
    ego_speed: FloatArray
    ego_velocity: FloatArray
    ego_arc: FloatArray  # (T,) along the route polyline
    route_xy: FloatArray
    route_yaw: FloatArray
    ego_size: FloatArray
    ids: npt.NDArray[np.int64]
    roles: list[str]
    categories: list[str]
    sizes: FloatArray
    static: npt.NDArray[np.bool_]
    xy: FloatArray  # (N, T, 2)
    yaw: FloatArray
    speed: FloatArray
    velocity: FloatArray
    arc: FloatArray  # (N, T) along each actor's own polyline (NaN for props)
    polylines: list[tuple[FloatArray, FloatArray] | None]  # per actor (xy, yaw), None for props


def _script(spec: ScenarioSpec, frames: int) -> _Script:
    plan, twin = spec.plan, spec.twin
    t = np.arange(frames) * DT_S
    ego, rows = None, []
    for actor in plan.actors:
        if actor.is_static:
            x, y, h = actor.static_pose  # type: ignore[misc]
            rows.append((actor, np.tile([x, y], (frames, 1)), np.full(frames, wrap_angle(h)), np.zeros(frames),
                         np.full(frames, np.nan), None))
            continue
        traj = actor.trajectory[twin]
        st = traj.state(t)
        poly_xy, poly_yaw, poly_s = _sample_path(traj.path, float(st["s"].min()) - POLYLINE_BEHIND_M,
                                                 float(st["s"].max()) + POLYLINE_AHEAD_M)
        arc = np.interp(st["s"], poly_s, _polyline_arc(poly_xy))
        item = (actor, np.stack([st["x"], st["y"]], axis=-1), wrap_angle(st["heading"]), np.asarray(st["speed"]), arc,
                (poly_xy, poly_yaw))
        if actor.role == EGO_ROLE:
            ego = item
        else:
            rows.append(item)
    if ego is None:
        raise ValueError(f"{spec.key}: the plan has no ego actor")
    e_actor, e_xy, e_yaw, e_speed, e_arc, (r_xy, r_yaw) = ego

    def vel(yaw, speed):
        return np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=-1)

    return _Script(
        ego_xy=e_xy, ego_yaw=e_yaw, ego_speed=e_speed, ego_velocity=vel(e_yaw, e_speed), ego_arc=e_arc,
        route_xy=r_xy, route_yaw=r_yaw, ego_size=np.asarray(e_actor.size, dtype=np.float64),
        ids=np.array([r[0].actor_id for r in rows], dtype=np.int64), roles=[r[0].role for r in rows],
        categories=[r[0].category for r in rows], sizes=np.stack([np.asarray(r[0].size, dtype=np.float64) for r in rows]),
        static=np.array([r[0].is_static for r in rows], dtype=bool), xy=np.stack([r[1] for r in rows]),
        yaw=np.stack([r[2] for r in rows]), speed=np.stack([r[3] for r in rows]),
        velocity=np.stack([vel(r[2], r[3]) for r in rows]), arc=np.stack([r[4] for r in rows]),
        polylines=[r[5] for r in rows],
    )


def _pad_polylines(polys: list[tuple[FloatArray, FloatArray] | None], m: int) -> tuple[FloatArray, FloatArray]:
    """(N, m, 2) and (N, m) polylines, each padded with its last point (NaN for props)."""
    xy = np.full((len(polys), m, 2), np.nan)
    yaw = np.full((len(polys), m), np.nan)
    for n, p in enumerate(polys):
        if p is None:
            continue
        k = p[0].shape[0]
        xy[n, :k], yaw[n, :k] = p
        xy[n, k:], yaw[n, k:] = p[0][-1], p[1][-1]
    return xy, yaw


class World:
    """B scenarios in lockstep (see the module docstring)."""

    def __init__(self, specs: list[ScenarioSpec], cfg: ClosedLoopConfig, labeller: LabellerConfig, replay_ego: bool):
        if not specs:
            raise ValueError("World needs at least one scenario")
        self.specs, self.cfg, self.replay_ego = specs, cfg, replay_ego
        self.b = len(specs)
        self.k0 = whole_frames(cfg.episode.start_s, "episode.start_s")
        self.period = whole_frames(cfg.episode.replan_period_s, "episode.replan_period_s")
        self.horizon = whole_frames(HORIZON_S, "horizon")
        self.frames = np.array([episode_frames(s, cfg) for s in specs], dtype=np.int64)  # (B,) planned episode lengths
        if int(self.frames.min()) <= self.k0 + 1:
            short = [s.key for s, f in zip(specs, self.frames, strict=True) if f <= self.k0 + 1]
            raise ValueError(f"episode.start_s={cfg.episode.start_s} s leaves no time to drive in {short}")
        self.t_max = int(self.frames.max()) + self.horizon + 1
        scripts = [_script(s, self.t_max) for s in specs]
        self.scripts = scripts
        n_max = max(len(s.ids) for s in scripts)
        m_max = max(max((p[0].shape[0] for p in s.polylines if p is not None), default=2) for s in scripts)
        r_max = max(s.route_xy.shape[0] for s in scripts)
        b, t = self.b, self.t_max
        self.n_actors = np.array([len(s.ids) for s in scripts])
        self.valid = np.zeros((b, n_max), dtype=bool)
        self.ids = np.full((b, n_max), -1, dtype=np.int64)
        self.sizes = np.full((b, n_max, 3), np.nan)
        self.static = np.zeros((b, n_max), dtype=bool)
        self.movable = np.zeros((b, n_max), dtype=bool)  # vehicles that may react (not the partner, not props)
        self.s_xy = np.full((b, n_max, t, 2), np.nan)
        self.s_yaw = np.full((b, n_max, t), np.nan)
        self.s_speed = np.full((b, n_max, t), np.nan)
        self.s_arc = np.full((b, n_max, t), np.nan)
        self.poly_xy = np.full((b, n_max, m_max, 2), np.nan)
        self.poly_yaw = np.full((b, n_max, m_max), np.nan)
        self.route_xy = np.zeros((b, r_max, 2))
        self.route_yaw = np.zeros((b, r_max))
        self.ego_size = np.stack([s.ego_size for s in scripts])
        self.rear_to_centre = cfg.vehicle.wheelbase_fraction * self.ego_size[:, 0] / 2.0
        for i, s in enumerate(scripts):
            n = len(s.ids)
            self.valid[i, :n] = True
            self.ids[i, :n], self.sizes[i, :n], self.static[i, :n] = s.ids, s.sizes, s.static
            self.movable[i, :n] = (~s.static) & np.array([r != PARTNER_ROLE for r in s.roles]) & np.array(
                [c in VEHICLE_CLASSES for c in s.categories])
            self.s_xy[i, :n], self.s_yaw[i, :n], self.s_speed[i, :n], self.s_arc[i, :n] = s.xy, s.yaw, s.speed, s.arc
            self.poly_xy[i, :n], self.poly_yaw[i, :n] = _pad_polylines(s.polylines, m_max)
            k = s.route_xy.shape[0]
            self.route_xy[i, :k], self.route_yaw[i, :k] = s.route_xy, s.route_yaw
            self.route_xy[i, k:], self.route_yaw[i, k:] = s.route_xy[-1], s.route_yaw[-1]
        self.s_velocity = np.stack([self.s_speed * np.cos(self.s_yaw), self.s_speed * np.sin(self.s_yaw)], axis=-1)
        # The world as it happens: starts as the script, overwritten where the closed loop departs from it.
        self.a_xy, self.a_yaw = self.s_xy.copy(), self.s_yaw.copy()
        self.a_speed, self.a_velocity = self.s_speed.copy(), self.s_velocity.copy()
        self.e_xy = np.stack([s.ego_xy for s in scripts])
        self.e_yaw = np.stack([s.ego_yaw for s in scripts])
        self.e_speed = np.stack([s.ego_speed for s in scripts])
        self.e_velocity = np.stack([s.ego_velocity for s in scripts])
        self.script_e_xy, self.script_e_yaw = self.e_xy.copy(), self.e_yaw.copy()
        self.script_e_velocity = self.e_velocity.copy()
        self.script_e_arc = np.stack([s.ego_arc for s in scripts])
        self.k = self.k0
        self.active = np.ones(b, dtype=bool)
        self.last_frame = self.frames - 1
        self.collisions: list[Collision | None] = [None] * b
        self.plans_log: list[list[PlanEntry]] = [[] for _ in range(b)]
        self.reactive = np.zeros((b, n_max), dtype=bool)
        self.reactive_since: list[dict[int, int]] = [{} for _ in range(b)]
        self.r_arc = np.full((b, n_max), np.nan)
        self.r_speed = np.full((b, n_max), np.nan)
        self.idm: IDMParams = labeller.idm  # the labeller's IDM and follower rule: one law for both
        self.follower_rule: FollowerRule = labeller.follower
        rear_x = self.e_xy[:, self.k0, 0] - self.rear_to_centre * np.cos(self.e_yaw[:, self.k0])
        rear_y = self.e_xy[:, self.k0, 1] - self.rear_to_centre * np.sin(self.e_yaw[:, self.k0])
        self.bicycle = BicycleState(rear_x, rear_y, self.e_yaw[:, self.k0].copy(), self.e_speed[:, self.k0].copy(),
                                    np.zeros(b), np.zeros(b))
        # The plan in force before the first answer: straight ahead at the current speed (history only).
        self.plans = make_plans(constant_velocity_waypoints(self.e_speed[:, self.k0]), self.e_xy[:, self.k0, 0],
                                self.e_xy[:, self.k0, 1], self.e_yaw[:, self.k0], self.rear_to_centre)
        self.plan_frame = np.full(b, self.k0, dtype=np.int64)

    # -- queries -----------------------------------------------------------------------------
    def replanning(self) -> bool:
        return (self.k - self.k0) % self.period == 0

    def rows(self) -> npt.NDArray[np.int64]:
        """Scenarios still running."""
        return np.flatnonzero(self.active)

    def done(self) -> bool:
        return not self.active.any()

    def ego_pose(self, rows, k: int | None = None) -> tuple[FloatArray, FloatArray]:
        k = self.k if k is None else k
        return self.e_xy[rows, k], self.e_yaw[rows, k]

    # -- followers -----------------------------------------------------------------------------
    def update_followers(self, rows: npt.NDArray[np.int64]) -> None:
        """Mark the vehicles found behind the ego in its lane (``agents=reactive``) as reacting from now on."""
        if self.cfg.agents != "reactive" or not rows.size:
            return
        k, kk = self.k, self.k + self.horizon
        cand_b, cand_n = np.nonzero(self.movable[rows] & ~self.reactive[rows])
        if not cand_b.size:
            return
        rb = rows[cand_b]
        path = self.s_xy[rb, cand_n, k : kk + 1]  # (C, K+1, 2) scripted future
        local, _ = to_local_frame(path, np.zeros(path.shape[:2]), self.e_xy[rb, k][:, None, :], self.e_yaw[rb, k][:, None])
        half = (self.ego_size[rb, 0] + self.sizes[rb, cand_n, 0]) / 2.0
        rule = self.follower_rule
        near = (local[:, 0, 0] < 0) & (np.hypot(local[:, 0, 0], local[:, 0, 1]) <= rule.max_gap_m + rule.lateral_m + half)
        if not near.any():
            return
        follows = np.zeros(near.shape, dtype=bool)
        follows[near] = find_followers(local[near], half[near], rule)
        for bi, n in zip(rb[follows].tolist(), cand_n[follows].tolist(), strict=True):
            self.reactive[bi, n] = True
            self.r_arc[bi, n] = self.s_arc[bi, n, k]
            self.r_speed[bi, n] = self.s_speed[bi, n, k]
            self.reactive_since[bi][int(self.ids[bi, n])] = k

    def _step_followers(self, rows: npt.NDArray[np.int64]) -> None:
        """Advance every reacting vehicle of ``rows`` from frame k to k + 1 (IDM, the ego at k its leader)."""
        sel = self.reactive[rows]
        pb, pn = np.nonzero(sel)
        if not pb.size:
            return
        rb, k = rows[pb], self.k
        paths, yaws = self.poly_xy[rb, pn], self.poly_yaw[rb, pn]  # (P, M, 2)
        s_e, lat, tangent = project_onto_paths(self.e_xy[rb, k][:, None, :], paths)
        s_e, lat, tangent = s_e[:, 0], lat[:, 0], tangent[:, 0]
        dyaw = wrap_angle(self.e_yaw[rb, k] - tangent)
        rule = self.follower_rule
        on_path = (np.abs(lat) <= rule.lateral_m) & (np.abs(dyaw) <= np.radians(rule.heading_deg))
        lead_s = np.where(on_path, s_e, np.nan)
        lead_v = self.e_speed[rb, k] * np.cos(dyaw)
        desired = self.s_speed[rb, pn, k : k + 2]  # (P, 2): this step's and the next's (the labeller's cap)
        half = (self.ego_size[rb, 0] + self.sizes[rb, pn, 0]) / 2.0
        s_new, v_new = follow_leaders(self.r_arc[rb, pn], self.r_speed[rb, pn], desired,
                                      np.stack([lead_s, np.full_like(lead_s, np.nan)], axis=-1),
                                      np.stack([lead_v, lead_v], axis=-1), half, self.idm)
        s1, v1 = s_new[:, 0], v_new[:, 0]
        xy, yaw = follow_paths(paths, yaws, s1[:, None])
        self.r_arc[rb, pn], self.r_speed[rb, pn] = s1, v1
        self.a_xy[rb, pn, k + 1], self.a_yaw[rb, pn, k + 1] = xy[:, 0], wrap_angle(yaw[:, 0])
        self.a_speed[rb, pn, k + 1] = v1
        self.a_velocity[rb, pn, k + 1] = v1[:, None] * np.stack([np.cos(yaw[:, 0]), np.sin(yaw[:, 0])], axis=-1)

    def follower_futures(self, b: int, k: int) -> dict[int, tuple[FloatArray, FloatArray, FloatArray]]:
        """Free-road futures of scenario ``b``'s reacting vehicles from frame k: what each would do with
        nobody ahead (the same IDM law), frames k+1 ... k+K -> {actor index: (xy, yaw, speed)}."""
        ns = np.flatnonzero(self.reactive[b])
        if not ns.size:
            return {}
        kk = self.horizon
        desired = self.s_speed[b, ns, k : k + kk]
        s, v = follow_leaders(self.r_arc[b, ns], self.r_speed[b, ns], desired, np.full(desired.shape, np.nan),
                              np.zeros(desired.shape), np.zeros(ns.size), self.idm)
        xy, yaw = follow_paths(self.poly_xy[b, ns], self.poly_yaw[b, ns], s)
        return {int(n): (xy[j], wrap_angle(yaw[j]), v[j]) for j, n in enumerate(ns)}

    # -- plans ---------------------------------------------------------------------------------
    def set_plans(self, rows: npt.NDArray[np.int64], waypoints: FloatArray, status: list[str],
                  reasons: list[str | None]) -> None:
        """New plans for ``rows`` (ego-frame waypoints at the current frame); a row whose status is not
        ``ok`` keeps its plan in force (its waypoints are ignored)."""
        ok = np.array([s == "ok" for s in status], dtype=bool)
        if ok.any():
            r = rows[ok]
            xy, yaw = self.e_xy[r, self.k], self.e_yaw[r, self.k]
            new = make_plans(waypoints[ok], xy[:, 0], xy[:, 1], yaw, self.rear_to_centre[r])
            self.plans.put(r, new)
            self.plan_frame[r] = self.k
        for j, bi in enumerate(rows.tolist()):
            self.plans_log[bi].append(PlanEntry(self.k, status[j], reasons[j], self.plans.centre_waypoints[bi].copy()))

    def log_replay_plans(self, rows: npt.NDArray[np.int64]) -> None:
        """``policy=expert``: the plan shown for a replanning step is the script's next 3 s."""
        steps = self.k + np.arange(1, NUM_WAYPOINTS + 1) * whole_frames(WAYPOINT_DT_S, "waypoint step")
        for bi in rows.tolist():
            self.plans_log[bi].append(PlanEntry(self.k, "replay", None, self.script_e_xy[bi, steps].copy()))

    # -- one step ------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance every running scenario from frame k to k + 1, then test for contact."""
        rows = self.rows()
        k = self.k
        self._step_followers(rows)
        if self.replay_ego:
            pass  # the ego's arrays already hold its script
        else:
            st = BicycleState(*(getattr(self.bicycle, f)[rows] for f in ("x", "y", "yaw", "speed", "accel", "curvature")))
            plans = self.plans.take(rows)
            accel, kappa = track(st, plans, k - self.plan_frame[rows], self.cfg.vehicle, self.cfg.controller)
            new = bicycle_step(st, accel, kappa)
            for f in ("x", "y", "yaw", "speed", "accel", "curvature"):
                getattr(self.bicycle, f)[rows] = getattr(new, f)
            r2c = self.rear_to_centre[rows]
            cx, cy, cyaw = centre_of(new, r2c)
            vel = centre_velocity(new, r2c)
            self.e_xy[rows, k + 1] = np.stack([cx, cy], axis=-1)
            self.e_yaw[rows, k + 1] = wrap_angle(cyaw)
            self.e_velocity[rows, k + 1] = vel
            self.e_speed[rows, k + 1] = np.hypot(vel[:, 0], vel[:, 1])
        self._contacts(rows, k + 1)
        self.k = k + 1
        finished = rows[(self.k >= self.frames[rows] - 1)]
        self.active[finished] = False

    def _boxes(self, rows, j: int) -> tuple[FloatArray, FloatArray]:
        ego = np.concatenate([self.e_xy[rows, j], self.e_yaw[rows, j, None], self.ego_size[rows, :2]], axis=-1)
        act = np.concatenate([self.a_xy[rows, :, j], self.a_yaw[rows, :, j, None], self.sizes[rows, :, :2]], axis=-1)
        return ego, act

    def _contacts(self, rows: npt.NDArray[np.int64], j: int) -> None:
        """Contacts within the step from frame j - 1 to j (the continuous test, ``swept_contacts``)."""
        ego0, act0 = self._boxes(rows, j - 1)
        ego1, act1 = self._boxes(rows, j)
        n = act1.shape[1]
        ego_path = np.broadcast_to(np.stack([ego0, ego1], axis=1)[:, None], (rows.size, n, 2, 5))
        hit, at = swept_contacts(ego_path, np.stack([act0, act1], axis=2))  # (R, N, 1), NaN (padding) never hits
        hit, at = hit[..., 0], at[..., 0]
        for r in np.flatnonzero(hit.any(axis=1)).tolist():
            bi = int(rows[r])
            if self.collisions[bi] is not None:
                continue
            n_hit = first_contact(hit[r], at[r], act1[r, :, :2], ego1[r, :2])  # the earliest, then the nearest
            self.collisions[bi] = self._classify(bi, n_hit, j, float(at[r, n_hit]))
            if self.cfg.episode.stop_at_collision:
                self.active[bi] = False
                self.last_frame[bi] = j

    def _classify(self, b: int, n: int, j: int, at: float) -> Collision:
        """nuPlan's collision types and at-fault rule (docs/closed-loop.md), at the poses where the
        contact in the step ending at frame j is classified: frame j's when the boxes overlap there,
        else (a pass-through between frames) the first touch, ``at`` of the way from frame j - 1."""
        m = self.cfg.metrics
        ego_v, act_v = self.e_velocity[b, j], self.a_velocity[b, n, j]
        f = min(max(at, 0.0), 1.0)

        def pose(xy: FloatArray, yaw: FloatArray) -> tuple[FloatArray, float]:
            return xy[j - 1] + f * (xy[j] - xy[j - 1]), float(yaw[j - 1] + f * wrap_angle(yaw[j] - yaw[j - 1]))

        xy, yaw = pose(self.e_xy[b], self.e_yaw[b])
        a_xy, a_yaw = pose(self.a_xy[b, n], self.a_yaw[b, n])
        length, width = self.ego_size[b, :2]
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        _, lat, _ = project_onto_paths(xy[None, None], self.route_xy[b][None])
        lateral = float(lat[0, 0])
        rear = xy - self.rear_to_centre[b] * heading
        to_actor = a_xy - rear
        angle = np.degrees(abs(float(wrap_angle(np.arctan2(to_actor[1], to_actor[0]) - yaw))))
        front_edge = np.array([*(xy + (length / 2) * heading), yaw, 1e-3, width])
        actor_box = np.array([*a_xy, a_yaw, *self.sizes[b, n, :2]])
        if self.e_speed[b, j] <= m.stopped_speed_mps:
            kind, fault = "stopped_ego", False
        elif self.a_speed[b, n, j] <= m.stopped_speed_mps:
            kind, fault = "stopped_track", True
        elif angle > m.rear_angle_deg:
            kind, fault = "active_rear", False
        elif bool(boxes_overlap(front_edge, actor_box)):
            kind, fault = "active_front", True
        else:  # a side hit is the ego's fault where it straddles lanes or has left its lane
            lane = self.specs[b].sim.lane_width_m
            kind, fault = "active_lateral", abs(lateral) + width / 2 > lane / 2 + 1e-6
        return Collision(frame=j, actor=n, actor_id=int(self.ids[b, n]), role=self.scripts[b].roles[n], kind=kind,
                         at_fault=bool(fault), impact_speed_mps=float(np.hypot(*(ego_v - act_v))), lateral_offset_m=lateral)

    # -- results -------------------------------------------------------------------------------
    def traces(self) -> list[EpisodeTrace]:
        out = []
        for b, (spec, s) in enumerate(zip(self.specs, self.scripts, strict=True)):
            n, last, planned = len(s.ids), int(self.last_frame[b]), int(self.frames[b])
            sl = slice(0, last + 1)
            out.append(EpisodeTrace(
                spec=spec, start_frame=self.k0, last_frame=last, planned_frames=planned,
                ego_xy=self.e_xy[b, sl].copy(), ego_yaw=self.e_yaw[b, sl].copy(), ego_speed=self.e_speed[b, sl].copy(),
                ego_velocity=self.e_velocity[b, sl].copy(), ego_size=self.ego_size[b].copy(), actor_ids=s.ids.copy(),
                actor_roles=list(s.roles), actor_categories=list(s.categories), actor_sizes=s.sizes.copy(),
                actor_static=s.static.copy(), actor_xy=self.a_xy[b, :n, sl].copy(), actor_yaw=self.a_yaw[b, :n, sl].copy(),
                actor_velocity=self.a_velocity[b, :n, sl].copy(), route_xy=s.route_xy.copy(),
                script_ego_xy=self.script_e_xy[b, :planned].copy(), script_ego_yaw=self.script_e_yaw[b, :planned].copy(),
                script_ego_velocity=self.script_e_velocity[b, :planned].copy(),
                script_actor_xy=self.s_xy[b, :n, :planned].copy(), script_actor_yaw=self.s_yaw[b, :n, :planned].copy(),
                script_actor_velocity=self.s_velocity[b, :n, :planned].copy(), lane_width_m=spec.sim.lane_width_m,
                collision=self.collisions[b], plans=self.plans_log[b], reactive=dict(self.reactive_since[b]),
            ))
        return out


__all__ = ["Collision", "EpisodeTrace", "PlanEntry", "World", "episode_frames"]
