"""Longitudinal motion: smooth speed profiles along a path.

A :class:`SpeedProfile` is a list of knots ``(t_i, s_i, v_i)``; between knots the speed follows a
half-cosine from ``v_i`` to ``v_{i+1}``, so the acceleration is continuous (zero at every knot) and
peaks at ``pi * |dv| / (2 T)``. Positions are the exact integral. Before the first knot and after
the last one the speed is constant. A :class:`Trajectory` puts a profile on a path with a time
shift and an arc-length offset (how time-shifted spawns are made). A :class:`SampledTrajectory`
is a motion given at every 0.1 s frame (the IDM followers of :func:`idm_follower`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ccot.constants import DT_S
from ccot.idm import IDMParams, follow_leaders
from ccot.sim.road import Path


class Infeasible(Exception):
    """A requested motion would need more than the allowed acceleration."""


@dataclass(frozen=True)
class SpeedProfile:
    t: np.ndarray  # (K,) [s] knot times, increasing
    s: np.ndarray  # (K,) [m] arc length at the knots
    v: np.ndarray  # (K,) [m/s] speed at the knots

    def eval(self, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, v, a) at times ``tq``."""
        tq = np.asarray(tq, dtype=np.float64)
        t, s, v = self.t, self.s, self.v
        if t.size == 1:
            return s[0] + v[0] * (tq - t[0]), np.full_like(tq, v[0]), np.zeros_like(tq)
        i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
        T = t[i + 1] - t[i]
        u = (tq - t[i]) / T
        dv = v[i + 1] - v[i]
        uc = np.clip(u, 0.0, 1.0)
        s_in = s[i] + T * (v[i] * uc + dv * (uc / 2 - np.sin(math.pi * uc) / (2 * math.pi)))
        v_in = v[i] + dv * (1 - np.cos(math.pi * uc)) / 2
        a_in = dv * math.pi * np.sin(math.pi * uc) / (2 * T)
        before = tq < t[0]
        after = tq > t[-1]
        s_out = np.where(before, s[0] + v[0] * (tq - t[0]), np.where(after, s[-1] + v[-1] * (tq - t[-1]), s_in))
        v_out = np.where(before, v[0], np.where(after, v[-1], v_in))
        a_out = np.where(before | after, 0.0, a_in)
        return s_out, v_out, a_out

    def time_at(self, s_target: float) -> float:
        """First time the profile reaches arc length ``s_target`` (it must be moving forward there)."""
        t, s, v = self.t, self.s, self.v
        if s_target <= s[0]:
            if v[0] <= 0:
                raise Infeasible("profile starts at rest beyond the target")
            return float(t[0] - (s[0] - s_target) / v[0])
        if s_target >= s[-1]:
            if v[-1] <= 0:
                raise Infeasible(f"profile stops at s={s[-1]:.1f} before reaching s={s_target:.1f}")
            return float(t[-1] + (s_target - s[-1]) / v[-1])
        i = int(np.searchsorted(s, s_target, side="right") - 1)
        while s[i + 1] <= s[i] and i + 1 < s.size - 1:  # skip standstill segments
            i += 1
        lo, hi = float(t[i]), float(t[i + 1])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if float(self.eval(np.array([mid]))[0][0]) < s_target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


class ProfileBuilder:
    """Appends knots; every method keeps the speed profile smooth (half-cosine ramps)."""

    def __init__(self, t0: float, s0: float, v0: float):
        self.t = [float(t0)]
        self.s = [float(s0)]
        self.v = [float(v0)]

    @property
    def now(self) -> tuple[float, float, float]:
        return self.t[-1], self.s[-1], self.v[-1]

    def _append(self, duration: float, v_new: float) -> None:
        if duration <= 1e-9:
            return
        t, s, v = self.now
        self.t.append(t + duration)
        self.s.append(s + duration * (v + v_new) / 2)
        self.v.append(float(v_new))

    def hold(self, duration: float) -> None:
        self._append(duration, self.v[-1])

    def hold_until_t(self, t_target: float) -> None:
        self.hold(t_target - self.t[-1])

    def hold_until_s(self, s_target: float) -> None:
        _, s, v = self.now
        if s_target <= s:
            return
        if v <= 0:
            raise Infeasible("cannot reach a position while at rest")
        self.hold((s_target - s) / v)

    def ramp(self, v_new: float, accel: float) -> None:
        """Change speed to ``v_new`` with peak acceleration ``accel``."""
        dv = abs(v_new - self.v[-1])
        if dv > 1e-9:
            self._append(math.pi * dv / (2 * accel), v_new)

    def ramp_ending_at(self, v_new: float, s_target: float, accel: float, max_accel: float) -> None:
        """Reach ``v_new`` exactly at ``s_target``: cruise, then ramp; steeper (up to ``max_accel``) if late."""
        _, s, v = self.now
        dv = abs(v_new - v)
        if dv <= 1e-9:
            return
        duration = math.pi * dv / (2 * accel)
        dist = duration * (v + v_new) / 2
        gap = s_target - s
        if gap >= dist:
            self.hold_until_s(s_target - dist)
            self._append(duration, v_new)
            return
        if gap <= 0 or v + v_new <= 0:
            raise Infeasible("target position already passed")
        duration = 2 * gap / (v + v_new)
        if math.pi * dv / (2 * duration) > max_accel:
            raise Infeasible(f"needs {math.pi * dv / (2 * duration):.2f} m/s^2 > {max_accel} m/s^2")
        self._append(duration, v_new)

    def build(self) -> SpeedProfile:
        return SpeedProfile(np.array(self.t), np.array(self.s), np.array(self.v))


@dataclass(frozen=True)
class Trajectory:
    """A profile placed on a path: ``s(t) = profile.s(t + time_shift) + s_offset``."""

    path: Path
    profile: SpeedProfile
    time_shift: float = 0.0
    s_offset: float = 0.0

    def state(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Kinematic state at times ``t``: x, y, heading, speed, accel, s (right-handed world)."""
        s, v, a = self.profile.eval(np.asarray(t, dtype=np.float64) + self.time_shift)
        s = s + self.s_offset
        x, y, h = self.path.pose(s)
        return {"x": x, "y": y, "heading": h, "speed": v, "accel": a, "s": s}

    def time_at(self, s_target: float) -> float:
        return self.profile.time_at(s_target - self.s_offset) - self.time_shift


@dataclass(frozen=True)
class SampledTrajectory:
    """A motion along a path sampled every ``dt`` from t = 0; linear between samples, constant
    speed before the first and after the last (the same interface as :class:`Trajectory`)."""

    path: Path
    s: np.ndarray  # (K,) [m] arc length at t = 0, dt, 2 dt, ...
    v: np.ndarray  # (K,) [m/s]
    dt: float = DT_S

    def state(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Kinematic state at times ``t``: x, y, heading, speed, accel, s (right-handed world)."""
        t = np.asarray(t, dtype=np.float64)
        grid = np.arange(self.s.size) * self.dt
        s = np.interp(t, grid, self.s)
        s = np.where(t < 0, self.s[0] + self.v[0] * t, s)
        s = np.where(t > grid[-1], self.s[-1] + self.v[-1] * (t - grid[-1]), s)
        v = np.interp(t, grid, self.v)
        acc = np.interp(t, grid[:-1] + self.dt / 2, np.diff(self.v) / self.dt) if self.s.size > 1 else np.zeros_like(t)
        x, y, h = self.path.pose(s)
        return {"x": x, "y": y, "heading": h, "speed": v, "accel": acc, "s": s}

    def time_at(self, s_target: float) -> float:
        if s_target <= self.s[0] or s_target > self.s[-1]:
            raise Infeasible(f"arc length {s_target:.1f} outside the sampled motion {self.s[0]:.1f}..{self.s[-1]:.1f}")
        return float(np.interp(s_target, self.s, np.arange(self.s.size) * self.dt))


def idm_follower(lead: Trajectory | SampledTrajectory, lead_length: float, own_length: float, frames: int,
                 desired_speed: float, extra_gap_m: float, p: IDMParams | None = None) -> SampledTrajectory:
    """A vehicle following ``lead`` along the same path with IDM (:mod:`ccot.idm`), like a driver.

    It starts at the leader's speed, its bumper ``extra_gap_m`` behind IDM's desired gap
    ``s0 + v T``, and keeps a desired speed of ``desired_speed``; it reacts to the leader's speed
    changes (a leader that brakes for a junction makes it brake too) instead of replaying them.

    Args:
        frames: samples (every DT_S from t = 0) to integrate.
    """
    p = p or IDMParams()
    t = np.arange(frames) * DT_S
    st = lead.state(t)
    half = (lead_length + own_length) / 2
    v0 = float(st["speed"][0])
    s0 = float(st["s"][0]) - half - (p.min_gap_m + v0 * p.headway_s + extra_gap_m)
    s, v = follow_leaders(np.array([s0]), np.array([v0]), np.full((1, frames - 1), desired_speed), st["s"][None, :-1],
                          st["speed"][None, :-1], np.array([half]), p)
    return SampledTrajectory(lead.path, np.concatenate([[s0], s[0]]), np.concatenate([[v0], v[0]]))
