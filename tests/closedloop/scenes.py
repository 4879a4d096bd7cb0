"""Hand-built closed-loop scenes: a crossing crash whose timing is known, built from the simulator's parts.

:func:`crossing_scene` puts the ego and a partner on straight crossing paths of a four-way
junction at constant speeds, timed to meet at ``t_conflict``; an IDM follower drives behind
each (the simulator's own :func:`ccot.sim.motion.idm_follower`). Braking at 2 m/s^2 from three
seconds before the conflict delays the ego by several metres, far more than the partner needs to
clear its path: the crash is avoidable for a planner that sees it coming (the oracle's horizon is
3 s), unavoidable for one that keeps its speed.
"""

from __future__ import annotations

import numpy as np

from ccot.geometry import boxes_overlap
from ccot.sim import PairPlan, SimConfig
from ccot.sim.motion import SpeedProfile, Trajectory, idm_follower
from ccot.sim.road import Junction, conflicts
from ccot.sim.scenario import PlannedActor, world_tracks

CAR = np.array([4.6, 1.93, 1.52])


def _constant(path, speed: float, s_at: float, t_at: float) -> Trajectory:
    """Constant speed along ``path``, at arc length ``s_at`` at time ``t_at``."""
    return Trajectory(path, SpeedProfile(np.array([0.0]), np.array([0.0]), np.array([speed])), s_offset=s_at - speed * t_at)


def crossing_scene(ego_speed: float = 10.0, partner_speed: float = 8.0, t_conflict: float = 6.0,
                   follower_gap_m: float = 2.0, extra_frames: int = 0) -> tuple[PairPlan, SimConfig]:
    """A plan whose accident twin is a straight crossing crash near ``t_conflict`` (module docstring)."""
    sim = SimConfig(seed=0, image_width=64, image_height=36)
    junction = Junction((0.0, 0.0), 0.0, (0, 1, 2, 3), sim.lane_width_m, sim.lanes_per_direction, sim.junction_half_size_m)
    conflict = conflicts(junction.arms, sim.lane_width_m, sim.lanes_per_direction,
                         sim.junction_half_size_m)["four_way_straight_straight"][0]
    mp_e, mp_o = junction.path(conflict.ego), junction.path(conflict.other)
    ego = _constant(mp_e.path, ego_speed, conflict.s_ego, t_conflict)
    other = _constant(mp_o.path, partner_speed, conflict.s_other, t_conflict)
    horizon = 200
    behind_e = idm_follower(ego, CAR[0], CAR[0], horizon, 1.1 * ego_speed, follower_gap_m)
    behind_o = idm_follower(other, CAR[0], CAR[0], horizon, 1.1 * partner_speed, follower_gap_m)
    actors = [PlannedActor(1001, "ego", "car", CAR.copy(), {"accident": ego}),
              PlannedActor(1002, "other", "car", CAR.copy(), {"accident": other}),
              PlannedActor(1003, "ego_behind", "car", CAR.copy(), {"accident": behind_e}),
              PlannedActor(1004, "other_behind", "car", CAR.copy(), {"accident": behind_o})]
    w = world_tracks(actors, "accident", horizon)
    boxes = w.boxes()
    hit = boxes_overlap(boxes[0], boxes[1])
    assert hit.any(), "the scene's pair never meets"
    frames = int(np.argmax(hit)) + 1 + extra_frames
    plan = PairPlan(index=0, seed=0, town="Town03", subtype_id=1, scenario_index=1, weather="Clear", time_of_day="Noon",
                    trajectory_class="four_way_straight_straight", junction=junction, conflict=conflict, actors=actors,
                    num_frames={"accident": frames}, impact_side="front", collision_intensity=1.0,
                    spawn_side="left")
    return plan, sim
