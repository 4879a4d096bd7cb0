"""The Intelligent Driver Model (IDM), vectorised: how reactive vehicles follow a leader.

One longitudinal law for every place where another vehicle responds to the ego: the labeller's
reactive followers under each counterfactual leaf, the simulator's followers, the closed loop.
Defaults are nuPlan's IDM agents (``idm_agents_observation.yaml``): headway 1.5 s, minimum gap
1 m, acceleration 1.0 m/s^2, comfortable deceleration 2.0 m/s^2, exponent 4; braking is bounded at
``max_brake_mps2`` (8 m/s^2, about a full emergency stop) and a vehicle never reverses.

    dv/dt = a [1 - (v / v0)^delta - (s* / s)^2],   s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))

with v the speed, v0 the desired speed, s the bumper-to-bumper gap to the leader and dv the
closing speed (own speed minus the leader's). Positions advance with the ballistic update
(constant acceleration over a step; a vehicle that would pass zero speed stops where it reaches 0).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pydantic import Field
from pydantic.dataclasses import dataclass as pydantic_dataclass

from ccot.config import STRICT_CONFIG
from ccot.constants import DT_S

FloatArray = npt.NDArray[np.float64]
_EPS = 1e-6


@pydantic_dataclass(frozen=True, config=STRICT_CONFIG)
class IDMParams:
    headway_s: float = Field(1.5, gt=0)  # [s] T, desired time gap
    min_gap_m: float = Field(1.0, ge=0)  # [m] s0, gap kept at standstill
    accel_mps2: float = Field(1.0, gt=0)  # [m/s^2] a, maximum acceleration
    decel_mps2: float = Field(2.0, gt=0)  # [m/s^2] b, comfortable deceleration
    exponent: float = Field(4.0, gt=0)  # delta
    max_brake_mps2: float = Field(8.0, gt=0)  # [m/s^2] hard bound of any deceleration


DEFAULT_IDM = IDMParams()


def idm_acceleration(
    speed: FloatArray, desired_speed: FloatArray, gap: FloatArray, closing_speed: FloatArray, p: IDMParams = DEFAULT_IDM
) -> FloatArray:
    """IDM acceleration [m/s^2], elementwise over broadcast arrays.

    Args:
        speed: own speed v [m/s] (>= 0).
        desired_speed: v0 [m/s]; 0 means "stay stopped" (a moving vehicle brakes, a stopped one stays).
        gap: bumper-to-bumper distance to the leader [m]; ``inf`` for a free road; <= 0 (touching)
            gives the hardest braking.
        closing_speed: dv = own speed - leader speed [m/s] (ignored on a free road).
        p: the parameters.

    Returns:
        Acceleration in [-max_brake_mps2, accel_mps2].
    """
    v = np.asarray(speed, dtype=np.float64)
    v0 = np.asarray(desired_speed, dtype=np.float64)
    gap = np.asarray(gap, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        free = np.where(v0 > _EPS, 1.0 - (v / np.maximum(v0, _EPS)) ** p.exponent, np.where(v > _EPS, -np.inf, 0.0))
        s_star = p.min_gap_m + np.maximum(0.0, v * p.headway_s + v * closing_speed / (2.0 * np.sqrt(p.accel_mps2 * p.decel_mps2)))
        interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, _EPS)) ** 2, 0.0)
        acc = p.accel_mps2 * (free - interaction)
    return np.clip(np.nan_to_num(acc, nan=-p.max_brake_mps2, neginf=-p.max_brake_mps2), -p.max_brake_mps2, p.accel_mps2)


def advance(s: FloatArray, v: FloatArray, acc: FloatArray, dt: float = DT_S) -> tuple[FloatArray, FloatArray]:
    """One ballistic step: (arc length, speed) after ``dt`` at constant ``acc``, never reversing."""
    v_new = v + acc * dt
    stops = v_new < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s_stop = s + np.where(acc < 0, -v * v / (2.0 * np.where(acc < 0, acc, -1.0)), 0.0)
    s_new = np.where(stops, s_stop, s + 0.5 * (v + np.maximum(v_new, 0.0)) * dt)
    return s_new, np.maximum(v_new, 0.0)


def follow_leaders(
    s0: FloatArray,
    v0: FloatArray,
    desired_speed: FloatArray,
    leader_s: FloatArray,
    leader_speed: FloatArray,
    half_lengths: FloatArray,
    p: IDMParams = DEFAULT_IDM,
    dt: float = DT_S,
) -> tuple[FloatArray, FloatArray]:
    """IDM followers behind leaders whose motion is known in advance, many rollouts at once.

    Every quantity is measured along the follower's own path (arc length from its position at
    step 0). Step k's state and the leader at step k give the acceleration over [k, k+1]. A
    follower never exceeds its desired speed of the next step (so one whose log stands still
    stays still), never reverses, and brakes at most ``p.max_brake_mps2``.

    Args:
        s0, v0: (..., F) follower arc length [m] and speed [m/s] at step 0.
        desired_speed: (..., F, K) IDM's v0 at steps 0 ... K-1 [m/s] (e.g. the logged speed).
        leader_s: (..., F, K) the leader's centre along the follower's path at steps 0 ... K-1 [m];
            ``nan`` or ``inf`` where the leader is not on the path (free road).
        leader_speed: (..., F, K) the leader's speed along the follower's path [m/s].
        half_lengths: (..., F) half the leader's length plus half the follower's [m] (centre gap
            minus this is the bumper gap).
        p: IDM parameters; dt: step [s].

    Returns:
        (s, v), each (..., F, K): the follower's arc length and speed at steps 1 ... K.
    """
    k_count = desired_speed.shape[-1]
    shape = leader_s.shape[:-1]
    s = np.broadcast_to(np.asarray(s0, dtype=np.float64), shape).copy()
    v = np.broadcast_to(np.asarray(v0, dtype=np.float64), shape).copy()
    out_s = np.empty(leader_s.shape)
    out_v = np.empty(leader_s.shape)
    lead = np.where(np.isfinite(leader_s), leader_s, np.inf) - half_lengths[..., None]  # the leader's rear bumper
    desired = np.broadcast_to(desired_speed, leader_s.shape)
    inv_v0 = 1.0 / np.maximum(desired, _EPS)
    cap = np.concatenate([desired[..., 1:], desired[..., -1:]], axis=-1)  # desired speed of the next step
    a, two_sqrt_ab = p.accel_mps2, 2.0 * np.sqrt(p.accel_mps2 * p.decel_mps2)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(k_count):
            gap = lead[..., k] - s
            gap = np.where(gap + half_lengths > 0, gap, np.inf)  # a leader behind the follower is not its leader
            s_star = p.min_gap_m + np.maximum(0.0, v * (p.headway_s + (v - leader_speed[..., k]) / two_sqrt_ab))
            acc = a * (1.0 - (v * inv_v0[..., k]) ** p.exponent - (s_star / np.maximum(gap, _EPS)) ** 2)
            acc = np.clip(acc, -p.max_brake_mps2, a)
            v_new = np.minimum(v + acc * dt, np.maximum(v, cap[..., k]))
            acc = (v_new - v) / dt
            s, v = advance(s, v, acc, dt)
            out_s[..., k], out_v[..., k] = s, v
    return out_s, out_v
