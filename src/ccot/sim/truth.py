"""Ground truth of a simulated scenario, in ccot's right-handed world frame.

Field names follow the loader's types (:mod:`ccot.data.types`) so that a round trip
(simulate -> write -> ``load_scenario``) compares like with like. Frames are the 1-based frame
numbers of the file names; per-frame arrays follow ``frames``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ccot.sim.scenario import WorldTracks


@dataclass(frozen=True)
class SimMeta:
    """What the meta file says, with the same fields as :class:`ccot.data.types.ScenarioMeta`."""

    carla_preset: str
    weather: str
    time_of_day: str
    colliding_ids: tuple[int, int] | None
    colliding_classes: tuple[str, str] | None
    collision_intensity: float | None
    collision_flag: str | None
    impact_side: str | None
    simulated_frames: int  # saved frames + 10
    colliding_agents: tuple[str, str]
    agent_ids: dict[str, int]  # ego, ego_behind, other, other_behind -> CARLA id
    road_type: str
    spawn_side: str
    ego_direction: str
    other_direction: str
    town: str
    type_id: int
    subtype_id: int
    scenario_index: int

    @property
    def is_accident(self) -> bool:
        return self.colliding_ids is not None


@dataclass
class SimEgo:
    """The viewing agent's own track (fields as :class:`ccot.data.types.EgoTrack`).

    For the infrastructure rig: ``actor_id`` and ``category`` are None, ``xyz`` is the sensor on
    its pole (``ego_to_world``'s origin, ``lidar_height`` above the road), velocities are zero and
    ``size`` is zeros (no box).
    """

    actor_id: int | None
    category: str | None
    xyz: npt.NDArray[np.float64]  # (T, 3) [m] origin of ego_to_world (vehicles: on the road, under the centre)
    yaw: npt.NDArray[np.float64]  # (T,) [rad]
    velocity: npt.NDArray[np.float64]  # (T, 2) [m/s] true velocity
    speed: npt.NDArray[np.float64]  # (T,) [m/s]
    accel: npt.NDArray[np.float64]  # (T,) [m/s^2] longitudinal
    size: npt.NDArray[np.float64]  # (3,) [m] l, w, h of the self row (id -100)
    lidar_height: float  # [m] LiDAR above the road (vehicles: lidar_to_ego z; the rig: ego_to_world z)


@dataclass
class SimActors:
    """Other actors in this agent's label files (fields as :class:`ccot.data.types.ActorTracks`).

    Positions, yaws and velocities are the truth at every frame; ``present`` says where the
    actor has a label row (within ``sensor_range_m``). Sorted by id, as the loader returns them.
    """

    ids: npt.NDArray[np.int64]  # (N,)
    categories: list[str]
    sizes: npt.NDArray[np.float64]  # (N, 3) [m]
    is_static: npt.NDArray[np.bool_]  # (N,)
    roles: list[str]  # ego / other / ego_behind / other_behind / background / prop
    present: npt.NDArray[np.bool_]  # (N, T)
    xyz: npt.NDArray[np.float64]  # (N, T, 3) [m] box centre
    yaw: npt.NDArray[np.float64]  # (N, T) [rad]
    velocity: npt.NDArray[np.float64]  # (N, T, 2) [m/s]
    speed: npt.NDArray[np.float64]  # (N, T) [m/s]
    num_lidar_pts: npt.NDArray[np.int64]  # (N, T) as written, 0 where absent
    visible: npt.NDArray[np.bool_]  # (N, T) as written, False where absent

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def index_of(self, actor_id: int) -> int | None:
        hits = np.flatnonzero(self.ids == actor_id)
        return int(hits[0]) if hits.size else None


@dataclass
class SimAgentView:
    agent: str  # ego_vehicle / other_vehicle / ...
    ego: SimEgo
    actors: SimActors


@dataclass
class SimulatedScenario:
    """One scenario folder written by the simulator, with its ground truth."""

    name: str  # Town03_type001_subtype0001_scenario00001
    scenario_type: str  # type1_subtype1_accident
    type_dir: Path
    split: str  # train / val / test
    meta: SimMeta
    trajectory_class: str  # one of ccot.sim.config.TRAJECTORY_CLASSES
    frames: npt.NDArray[np.int64]  # (T,) 1..T
    collision_frame: int | None  # last saved frame of an accident, None for a normal twin
    agents: dict[str, SimAgentView]  # views written, by agent folder name
    world: WorldTracks  # every actor at every frame (roles, ids, boxes, velocities)
    pair_index: int
    notes: list[str] = field(default_factory=list)

    @property
    def is_accident(self) -> bool:
        return self.scenario_type.endswith("_accident")

    @property
    def key(self) -> str:
        return f"{self.scenario_type}/{self.name}"
