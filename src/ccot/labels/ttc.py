"""Time to collision between oriented ground-plane boxes (nuPlan's definition), vectorised.

TTC at a state: move the ego and every actor forward at their current velocities (yaw held) in
``dt_s`` steps up to ``horizon_s``; TTC is the first step time at which the boxes overlap (0 if
they overlap now), infinity if they never do within the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ccot.geometry import boxes_overlap


@dataclass(frozen=True)
class TTCConfig:
    horizon_s: float = 3.0  # [s] look-ahead of one TTC evaluation
    dt_s: float = 0.1  # [s] step of the constant-velocity projection
    threshold_s: float = 3.0  # [s] below this a state / leaf is Unsafe

    @property
    def num_steps(self) -> int:
        return int(round(self.horizon_s / self.dt_s))

    @classmethod
    def from_cfg(cls, cfg) -> TTCConfig:
        return cls(**{k: float(cfg[k]) for k in cls.__dataclass_fields__ if k in cfg})


def time_to_collision(
    ego_xy: npt.NDArray[np.float64],
    ego_yaw: npt.NDArray[np.float64],
    ego_velocity: npt.NDArray[np.float64],
    ego_size: npt.NDArray[np.float64],
    actor_xy: npt.NDArray[np.float64],
    actor_yaw: npt.NDArray[np.float64],
    actor_velocity: npt.NDArray[np.float64],
    actor_size: npt.NDArray[np.float64],
    cfg: TTCConfig = TTCConfig(),
) -> npt.NDArray[np.float64]:
    """TTC of the ego against each actor, for S independent states at once.

    Args:
        ego_xy: (S, 2) [m]; ego_yaw: (S,) [rad]; ego_velocity: (S, 2) [m/s].
        ego_size: (2,) ego length, width [m].
        actor_xy: (S, N, 2); actor_yaw: (S, N); actor_velocity: (S, N, 2).
        actor_size: (N, 2) length, width [m].

    Returns:
        (S, N) TTC in seconds, ``inf`` where no overlap happens within the horizon.
    """
    ego_xy = np.asarray(ego_xy, dtype=np.float64)
    s_count, n_count = actor_xy.shape[0], actor_xy.shape[1]
    if n_count == 0:
        return np.full((s_count, 0), np.inf)
    times = np.arange(cfg.num_steps + 1) * cfg.dt_s  # (K,)
    ego_c = ego_xy[:, None, :] + ego_velocity[:, None, :] * times[None, :, None]  # (S, K, 2)
    act_c = actor_xy[:, :, None, :] + actor_velocity[:, :, None, :] * times[None, None, :, None]  # (S, N, K, 2)
    dist = np.linalg.norm(act_c - ego_c[:, None], axis=-1)  # (S, N, K)
    # Bounding circles: boxes farther apart than the sum of their half-diagonals cannot touch.
    reach = np.hypot(ego_size[0], ego_size[1]) / 2 + np.hypot(actor_size[:, 0], actor_size[:, 1]) / 2
    with np.errstate(invalid="ignore"):
        cand = dist <= reach[None, :, None] + 1e-6
    hit = np.zeros(cand.shape, dtype=bool)
    si, ni, ki = np.nonzero(cand)
    if si.size:
        ego_box = np.column_stack([ego_c[si, ki], ego_yaw[si], np.full(si.size, ego_size[0]), np.full(si.size, ego_size[1])])
        act_box = np.column_stack([act_c[si, ni, ki], actor_yaw[si, ni], actor_size[ni, 0], actor_size[ni, 1]])
        hit[si, ni, ki] = boxes_overlap(ego_box, act_box)
    first = np.argmax(hit, axis=-1)
    return np.where(hit.any(axis=-1), times[first], np.inf)


def min_ttc(ttc: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Minimum over actors (last axis); inf with no actor."""
    return ttc.min(axis=-1) if ttc.shape[-1] else np.full(ttc.shape[:-1], np.inf)
