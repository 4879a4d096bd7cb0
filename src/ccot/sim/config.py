"""Simulator settings as a frozen dataclass, built from the Hydra node of ``configs/simulate.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from ccot.data.types import AGENTS, TIMES_OF_DAY, WEATHERS

TRAJECTORY_CLASSES = (
    "four_way_straight_straight",  # both straight, the other from the side (straight crossing paths)
    "four_way_straight_left_side",  # one straight, the other turns left, from the side
    "four_way_straight_left_opposite",  # one straight, the other turns left, from the opposite arm
    "four_way_left_right_opposite",  # one turns left, the opposite one turns right (same exit)
    "three_way_one_straight",  # T junction: one goes straight, the other turns
    "three_way_both_turn",  # T junction: both turn
)
RUNNER_KEYS = ("out_dir", "overwrite", "num_workers", "progress")  # read by ccot.sim.cli, not the simulation
VEHICLE_AGENTS = ("ego_vehicle", "other_vehicle", "ego_vehicle_behind", "other_vehicle_behind")


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator reads (units in the names: m, s, m/s, m/s^2, deg).

    See ``configs/simulate.yaml`` for what each value is for.
    """

    num_scenarios: int = 20  # scenario folders in total (accident + normal twins); pairs = ceil(N / 2)
    seed: int = 0
    agents: tuple[str, ...] = ("ego_vehicle", "other_vehicle")
    image_width: int = 320
    image_height: int = 180
    jpeg_quality: int = 85
    accident_frames_min: int = 40
    accident_frames_max: int = 100
    normal_frames_min: int = 80
    normal_frames_max: int = 100
    trajectory_classes: dict[str, float] = field(default_factory=lambda: {c: 1.0 for c in TRAJECTORY_CLASSES})
    subtype2_fraction: float = 0.5
    towns: tuple[str, ...] = ("Town01", "Town02", "Town03", "Town04", "Town05", "Town07")
    weathers: tuple[str, ...] = WEATHERS
    times_of_day: tuple[str, ...] = TIMES_OF_DAY
    lane_width_m: float = 3.5
    lanes_per_direction: int = 2
    junction_half_size_m: float = 10.0
    background_vehicles: int = 3
    parked_props: int = 4
    speed_min_mps: float = 5.0
    speed_max_mps: float = 12.0
    max_accel_mps2: float = 3.0
    comfort_accel_mps2: float = 2.0
    lateral_accel_mps2: float = 3.0
    sensor_range_m: float = 100.0
    camera_visible_range_m: float = 60.0
    lidar_height_m: float = 1.94
    render_range_m: float = 150.0
    clearance_m: float = 0.5
    split_ratios: tuple[float, float, float] = (0.70, 0.15, 0.15)
    max_attempts: int = 400

    def __post_init__(self) -> None:
        if self.num_scenarios < 1:
            raise ValueError(f"num_scenarios={self.num_scenarios}; expected at least 1 scenario folder")
        bad = [a for a in self.agents if a not in VEHICLE_AGENTS]
        if bad or not self.agents:
            raise ValueError(f"agents={list(self.agents)}: the simulator writes vehicle agents only, "
                             f"a non-empty subset of {VEHICLE_AGENTS} (not {bad or 'nothing'}; infrastructure is not simulated)")
        if "ego_vehicle" not in self.agents:
            raise ValueError(f"agents={list(self.agents)} must include ego_vehicle (the loader's default agent)")
        if self.image_width < 16 or self.image_height < 16:
            raise ValueError(f"image {self.image_width}x{self.image_height} px is too small; use at least 16x16")
        if not 1 <= self.jpeg_quality <= 95:
            raise ValueError(f"jpeg_quality={self.jpeg_quality}; expected 1..95 (PIL's useful range)")
        if not 2 <= self.accident_frames_min <= self.accident_frames_max:
            raise ValueError(f"accident frames {self.accident_frames_min}..{self.accident_frames_max}: expected 2 <= min <= max")
        if not 2 <= self.normal_frames_min <= self.normal_frames_max:
            raise ValueError(f"normal frames {self.normal_frames_min}..{self.normal_frames_max}: expected 2 <= min <= max")
        if self.accident_frames_max > 999 or self.normal_frames_max > 999:
            raise ValueError("at most 999 frames per recording (frame numbers have 3 digits)")
        unknown = set(self.trajectory_classes) - set(TRAJECTORY_CLASSES)
        if unknown:
            raise ValueError(f"trajectory_classes has unknown classes {sorted(unknown)}; expected keys from {TRAJECTORY_CLASSES}")
        if not any(w > 0 for w in self.trajectory_classes.values()) or any(w < 0 for w in self.trajectory_classes.values()):
            raise ValueError(f"trajectory_classes weights {dict(self.trajectory_classes)} must be >= 0 with one > 0")
        for name, allowed, values in (("weathers", WEATHERS, self.weathers), ("times_of_day", TIMES_OF_DAY, self.times_of_day)):
            if not values or set(values) - set(allowed):
                raise ValueError(f"{name}={list(values)}; expected a non-empty subset of {allowed}")
        if not self.towns or any(not t.startswith("Town") for t in self.towns):
            raise ValueError(f"towns={list(self.towns)}; expected names like Town03")
        if not 0.0 < self.speed_min_mps <= self.speed_max_mps:
            raise ValueError(f"speeds {self.speed_min_mps}..{self.speed_max_mps} m/s: expected 0 < min <= max")
        if len(self.split_ratios) != 3 or any(r < 0 for r in self.split_ratios) or sum(self.split_ratios) <= 0:
            raise ValueError(f"split_ratios={list(self.split_ratios)}; expected three non-negative train/val/test ratios")
        if self.lanes_per_direction < 1 or self.junction_half_size_m <= self.lanes_per_direction * self.lane_width_m:
            raise ValueError("junction_half_size_m must exceed lanes_per_direction * lane_width_m (the road half width)")

    @property
    def num_pairs(self) -> int:
        return (self.num_scenarios + 1) // 2

    @classmethod
    def from_cfg(cls, cfg: Any) -> SimConfig:
        """Build from a Hydra/OmegaConf node or a dict; nested ``image``/``frames``/... groups are flattened."""
        from ccot.config import to_container

        raw = to_container(cfg) if not isinstance(cfg, dict) else dict(cfg)
        flat: dict[str, Any] = {}
        groups = {
            "image": {"width": "image_width", "height": "image_height", "jpeg_quality": "jpeg_quality"},
            "frames": {"accident_min": "accident_frames_min", "accident_max": "accident_frames_max",
                       "normal_min": "normal_frames_min", "normal_max": "normal_frames_max"},
        }
        names = {f.name for f in fields(cls)}
        for key, value in raw.items():
            if key in groups and isinstance(value, dict):
                for sub, v in value.items():
                    if sub not in groups[key]:
                        raise ValueError(f"unknown simulate config key {key}.{sub}; expected one of {sorted(groups[key])}")
                    flat[groups[key][sub]] = v
            elif key in ("world", "traffic", "sensors", "scenario") and isinstance(value, dict):
                for sub, v in value.items():
                    if sub not in names:
                        raise ValueError(f"unknown simulate config key {key}.{sub}")
                    flat[sub] = v
            elif key in names:
                flat[key] = value
            elif key not in RUNNER_KEYS:
                raise ValueError(f"unknown simulate config key {key!r}; expected one of {sorted(names | set(RUNNER_KEYS))}")
        for key in ("agents", "towns", "weathers", "times_of_day", "split_ratios"):
            if key in flat:
                flat[key] = tuple(flat[key])
        if "trajectory_classes" in flat:
            flat["trajectory_classes"] = {str(k): float(v) for k, v in dict(flat["trajectory_classes"]).items()}
        return cls(**flat)


__all__ = ["AGENTS", "SimConfig", "TRAJECTORY_CLASSES", "VEHICLE_AGENTS"]
