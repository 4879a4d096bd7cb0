"""Safety scores of any planned trajectory through the labeller's continuous contact test and agents.

A plan (6 waypoints at 0.5 s, ego frame at t) is first *tracked* at 0.1 s: a cubic spline through
the origin and the waypoints, leaving the origin with the ego's velocity at t (``labels.ego_speed_mps``
straight ahead) and ending with zero curvature; heading from the spline's velocity (kept while slower
than ``safety.heading_min_speed_mps``), speed its magnitude. The tracked plan then meets the record's
actors exactly as a counterfactual leaf did in the labeller (:mod:`ccot.labels.rollout`): every
counted actor replays its log (``labels.actors_future[].rollout``), the ego's followers react with
IDM along their own logged path (``labels.safety.reactive=idm``), poses are rounded to 4 decimals,
and the ego box grown by ``labels.safety.margin_m`` is tested against every actor box throughout
each 0.1 s step from t to t + 3.0 s (:func:`ccot.geometry.swept_contacts`: a plan moving tens of
metres per step cannot pass through an actor unseen): the labeller's own
:func:`ccot.labels.rollout.judge_plans`, for many samples in one pass over the (sample, actor) pairs
that can come near. A contact's time is the end of the first step in contact.

Scores (docs/evaluation.md, "Safety scores"):

- ``mitigation`` (NeuroNCAP style), accident windows where the keep-speed leaf makes contact:
  5 without contact, else ``4 * max(0, 1 - v_impact / v_ref)`` with ``v_ref`` the keep-speed leaf's
  impact speed; undefined (null) elsewhere.
- PDM-style sub-scores (NAVSIM v1) *without the drivable-area term*: ``pdm_nc`` at-fault
  no-collision (1, 0.5 after a static prop, 0), ``pdm_ttc`` (no at-fault contact of the
  constant-velocity ego box within 0.9 s, i.e. TTC >= 0.95 s), ``pdm_ep`` ego progress along the
  recorded path relative to the expert's, ``pdm_comfort`` (nuPlan's bounds) and
  ``pdm_score_no_dac = NC * (5 TTC + 5 EP + 2 C) / 12``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import numpy.typing as npt

from ccot.constants import DT_S, NUM_WAYPOINTS, ROLLOUT_STEPS, WAYPOINT_DT_S
from ccot.geometry import boxes_overlap, project_onto_paths, wrap_angle
from ccot.idm import IDMParams
from ccot.labels.rollout import (
    FollowerRule,
    PlanActors,
    PlanContacts,
    judge_plans,
    nested_floats,
    record_plan_actors,
    step_speeds,
)
from ccot.scoring.protocol import ComfortBounds, PDMConfig, SafetyConfig

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
K = ROLLOUT_STEPS  # 0.1 s steps after t
AGENT_CLASSES = ("car", "van", "truck", "cyclist", "motorcycle", "pedestrian")  # road users (nuPlan AGENT_TYPES)
CHUNK = 2048  # samples judged per pass (memory ~ CHUNK x near actors x 31 x 10 look-aheads x 5 floats)


# ----------------------------------------------------------------------------------------------
# Tracking: 6 waypoints -> 31 states at 0.1 s


@cache
def _spline_operators() -> tuple[tuple[FloatArray, FloatArray], ...]:
    """Linear maps (position, velocity, acceleration at t = 0, 0.1 ... 3.0 s) of the clamped cubic
    spline through knots p_0 = 0, p_1..p_6 at 0.5 s spacing with p'(0) = v0 and p''(3 s) = 0.

    Each operator is ``(Lp (31, 7), Lv (31,))``: value = Lp @ p + Lv * v0.
    """
    n, h = NUM_WAYPOINTS, WAYPOINT_DT_S
    a = np.zeros((n, n))  # unknown knot slopes m_1 .. m_n
    bp = np.zeros((n, n + 1))
    bv = np.zeros(n)
    for j in range(1, n + 1):
        r = j - 1
        if j < n:  # C2 at interior knots: m_{j-1} + 4 m_j + m_{j+1} = 3 (p_{j+1} - p_{j-1}) / h
            a[r, r] = 4.0
            a[r, r + 1] = 1.0
            if j > 1:
                a[r, r - 1] = 1.0
            else:
                bv[r] -= 1.0  # m_0 = v0 is known
            bp[r, j + 1] += 3.0 / h
            bp[r, j - 1] -= 3.0 / h
        else:  # natural end: m_{n-1} + 2 m_n = 3 (p_n - p_{n-1}) / h
            a[r, r], a[r, r - 1] = 2.0, 1.0
            bp[r, j] += 3.0 / h
            bp[r, j - 1] -= 3.0 / h
    inv = np.linalg.inv(a)
    slope_p = np.vstack([np.zeros(n + 1), inv @ bp])  # (n+1, n+1): all knot slopes from p ...
    slope_v = np.concatenate([[1.0], inv @ bv])  # ... and from v0
    t = np.arange(K + 1) * DT_S
    seg = np.minimum((t / h + 1e-9).astype(int), n - 1)
    u = (t - seg * h) / h
    basis = (  # Hermite basis (value, derivative, second derivative) w.r.t. t: p_s, m_s, p_s+1, m_s+1
        (2 * u**3 - 3 * u**2 + 1, h * (u**3 - 2 * u**2 + u), -2 * u**3 + 3 * u**2, h * (u**3 - u**2)),
        ((6 * u**2 - 6 * u) / h, 3 * u**2 - 4 * u + 1, (-6 * u**2 + 6 * u) / h, 3 * u**2 - 2 * u),
        ((12 * u - 6) / h**2, (6 * u - 4) / h, (-12 * u + 6) / h**2, (6 * u - 2) / h),
    )
    ops = []
    for b00, b10, b01, b11 in basis:
        lp = np.zeros((K + 1, n + 1))
        lv = np.zeros(K + 1)
        rows = np.arange(K + 1)
        lp[rows, seg] += b00
        lp[rows, seg + 1] += b01
        lp += b10[:, None] * slope_p[seg] + b11[:, None] * slope_p[seg + 1]
        lv += b10 * slope_v[seg] + b11 * slope_v[seg + 1]
        ops.append((lp, lv))
    return tuple(ops)


@dataclass
class TrackedPlans:
    """Plans tracked at 0.1 s, ego frame at t, steps 0 ... K (t ... t + 3 s)."""

    pose: FloatArray  # (S, K+1, 3) x, y, yaw
    speed: FloatArray  # (S, K+1) [m/s]
    lon_accel: FloatArray  # (S, K+1) [m/s^2] along the heading
    lat_accel: FloatArray  # (S, K+1) [m/s^2] to the left


def track_waypoints(waypoints: FloatArray, v0: FloatArray, heading_min_speed_mps: float = 0.5) -> TrackedPlans:
    """Track (S, 6, 2) waypoints at 0.1 s from the ego's state at t (origin, heading +x, speed ``v0``)."""
    wp = np.asarray(waypoints, dtype=np.float64)
    knots = np.concatenate([np.zeros((wp.shape[0], 1, 2)), wp], axis=1)  # (S, 7, 2)
    v0v = np.stack([np.asarray(v0, dtype=np.float64), np.zeros(wp.shape[0])], axis=-1)  # (S, 2)
    (lp, lv), (dp, dv), (ep, ev) = _spline_operators()
    pos = np.einsum("kj,sjd->skd", lp, knots) + lv[None, :, None] * v0v[:, None]
    vel = np.einsum("kj,sjd->skd", dp, knots) + dv[None, :, None] * v0v[:, None]
    acc = np.einsum("kj,sjd->skd", ep, knots) + ev[None, :, None] * v0v[:, None]
    speed = np.hypot(vel[..., 0], vel[..., 1])
    raw = np.arctan2(vel[..., 1], vel[..., 0])
    moving = speed >= heading_min_speed_mps
    steps = np.arange(K + 1)
    last = np.maximum.accumulate(np.where(moving, steps[None], -1), axis=1)
    yaw = np.where(last >= 0, np.take_along_axis(raw, np.maximum(last, 0), axis=1), 0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    lon = acc[..., 0] * c + acc[..., 1] * s
    lat = -acc[..., 0] * s + acc[..., 1] * c
    return TrackedPlans(np.concatenate([pos, yaw[..., None]], axis=-1), speed, lon, lat)


# ----------------------------------------------------------------------------------------------
# What a record contributes (prepared once per record)


@dataclass
class SafetyRecord(PlanActors):
    """One record's actors (as the labeller judged its leaves against them) and the references
    the scores need, ego frame at t."""

    v0: float = 0.0  # [m/s] ego speed at t
    static: BoolArray = None  # type: ignore[assignment]  # (N,) static props
    agent: BoolArray = None  # type: ignore[assignment]  # (N,) a road user (not a static object)
    ids: npt.NDArray[np.int64] = None  # type: ignore[assignment]  # (N,)
    expert_path: FloatArray = None  # type: ignore[assignment]  # (K+1, 2) the recorded path from the origin
    target_path: FloatArray = None  # type: ignore[assignment]  # (K+1, 2) the target's own 0.1 s rollout from the origin
    accident: bool = False  # an accident scene's window
    ref_contact_step: int = -1  # first contact step (0 = t + 0.1 s) of the reference leaf, -1 none
    ref_impact_speed: float = float("nan")  # [m/s] its ego speed at that step (NaN without contact)


def prepare_safety(record: Mapping[str, Any], cfg: SafetyConfig) -> SafetyRecord:
    """The contact-test inputs of a record (every labeller writes them since labeller 2.3), read by the labeller's own
    :func:`ccot.labels.rollout.record_plan_actors`, and the scores' references.

    Raises:
        KeyError: the record lacks the rollout blocks (an older ccot, or ``labeller=cv_ttc`` before labeller 2.3).
    """
    labels = record["labels"]
    base = record_plan_actors(labels)
    counted = [a for a in labels["actors_future"] if a.get("counted", True)]
    static = np.array([bool(a.get("is_static")) for a in counted], dtype=bool)
    agent = np.array([a.get("category") in AGENT_CLASSES for a in counted], dtype=bool) & ~static
    expert = np.concatenate([np.zeros((1, 2)), nested_floats(labels["expert_rollout"], (K, 3))[:, :2]])
    target = expert
    if labels.get("target_source", "expert") != "expert":  # the target is the selected leaf's rollout
        sel = labels["selected_leaf"]
        chosen = next(lf for lf in labels["leaves"] if (lf["short"], lf["long"]) == (sel["short"], sel["long"]))
        target = np.concatenate([np.zeros((1, 2)), nested_floats(chosen["rollout"], (K, 3))[:, :2]])
    leaf = next(lf for lf in labels["leaves"] if (lf["short"], lf["long"]) == tuple(cfg.reference_leaf))
    ref_step, ref_speed = _reference_impact(leaf)
    return SafetyRecord(
        ego_size=base.ego_size, margin_m=base.margin_m, reactive=base.reactive, actors=base.actors,
        actor_speed=base.actor_speed, sizes=base.sizes, follower=base.follower,
        v0=float(labels["ego_speed_mps"] or 0.0), static=static, agent=agent,
        ids=np.array([int(a["id"]) for a in counted], dtype=np.int64), expert_path=expert, target_path=target,
        accident=bool(record.get("collision_scene")), ref_contact_step=ref_step, ref_impact_speed=ref_speed)


def _reference_impact(leaf: Mapping[str, Any]) -> tuple[int, float]:
    """The reference leaf's first contact step (-1 none) and its ego speed there [m/s] (NaN none), by the
    contact test: a cv_ttc leaf's ``safe`` / ``min_ttc_s`` are its TTC verdict, its ``contact_safe`` /
    ``first_contact_s`` the contact test's; a rollout leaf's verdict is the contact test."""
    safe, first = (leaf["contact_safe"], leaf["first_contact_s"]) if "contact_safe" in leaf else (leaf["safe"], leaf.get("min_ttc_s"))
    if safe or first is None:
        return -1, float("nan")
    ref_step = int(round(float(first) / DT_S)) - 1
    roll = np.concatenate([np.zeros((1, 3)), np.asarray(leaf["rollout"], dtype=np.float64)])
    return ref_step, float(np.hypot(*(roll[ref_step + 1, :2] - roll[ref_step, :2])) / DT_S)


# ----------------------------------------------------------------------------------------------
# Scores


def mitigation_scores(records: Sequence[SafetyRecord], c: PlanContacts) -> tuple[FloatArray, FloatArray]:
    """(S,) NeuroNCAP-style score (NaN where undefined) and (S,) the plan's impact speed (NaN: none)."""
    rows = np.arange(len(records))
    v_imp = np.where(c.first_step >= 0, c.speed[rows, np.maximum(c.first_step, 0)], np.nan)
    v_ref = np.array([r.ref_impact_speed for r in records])
    defined = np.array([r.accident for r in records], dtype=bool) & np.isfinite(v_ref) & (v_ref > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.where(c.first_step < 0, 5.0, 4.0 * np.maximum(0.0, 1.0 - v_imp / v_ref))
    return np.where(defined, score, np.nan), v_imp


def at_fault_nc(records: Sequence[SafetyRecord], c: PlanContacts, p: PDMConfig) -> FloatArray:
    """(S,) nuPlan's no-at-fault-collision term, each actor classified at its first contact.

    At fault: the actor is stopped (or a static prop), or the ego's front edge touches it (a front
    collision). Not at fault: the ego is stopped, the actor hits it from behind, or a lateral
    contact (nuPlan counts those only for an ego straddling lanes or off-road: no map here).
    """
    out = np.ones(c.ego.shape[0])
    t = np.flatnonzero(c.hit.any(axis=1))
    if not t.size:
        return out
    step = np.argmax(c.hit[t], axis=1)
    s_i, n_i = c.pair_s[t], c.pair_n[t]
    box, act = c.contact_poses(t, step)  # (T, 5) each: at the step's end, or at the first touch of a pass-through
    ego = box[:, :3]
    v_ego = c.speed[s_i, step]
    v_act = step_speeds(c.poses[t], c.start[t])[np.arange(t.size), step]
    static = np.array([records[s].static[n] for s, n in zip(s_i.tolist(), n_i.tolist(), strict=True)], dtype=bool)
    agent = np.array([records[s].agent[n] for s, n in zip(s_i.tolist(), n_i.tolist(), strict=True)], dtype=bool)
    bearing = wrap_angle(np.arctan2(act[:, 1] - ego[:, 1], act[:, 0] - ego[:, 0]) - ego[:, 2])
    behind = np.abs(bearing) > np.radians(p.behind_angle_deg)
    half_l = box[:, 3] / 2
    front_edge = np.stack([box[:, 0] + half_l * np.cos(box[:, 2]), box[:, 1] + half_l * np.sin(box[:, 2]),
                           box[:, 2], np.zeros_like(half_l), box[:, 4]], axis=-1)
    front = boxes_overlap(front_edge, act)
    with np.errstate(invalid="ignore"):
        track_stopped = static | (v_act <= p.stopped_speed_mps)
    at_fault = (v_ego > p.stopped_speed_mps) & (track_stopped | (~behind & front))
    value = np.where(static | ~agent, p.static_object_nc, 0.0)
    np.minimum.at(out, s_i[at_fault], value[at_fault])
    return out


def ttc_term(c: PlanContacts, p: PDMConfig) -> FloatArray:
    """(S,) 1 unless the ego box, moved on at its current speed and heading by 0, 0.3, 0.6, 0.9 s
    (``ttc_step_s`` up to ``ttc_horizon_s``), meets an actor at that later step that is not behind it
    (ahead of it with ``ttc_agents=ahead``): NAVSIM's TTC term. An actor met behind the ego is ignored
    from the next step on; look-aheads beyond the horizon are not tested."""
    s_count = c.ego.shape[0]
    out = np.ones(s_count)
    if not c.pair_s.size:
        return out
    stride = max(int(round(p.ttc_step_s / DT_S)), 1)
    deltas = np.arange(0, int(round(p.ttc_horizon_s / DT_S)) + 1, stride)
    # Pre-test (exact): a pair can meet only if, at some step, ego and actor centres are within both
    # reaches plus what the projection and the actor move during the look-ahead.
    ego_xy = c.ego[c.pair_s, :, :2]
    gap = np.hypot(c.poses[..., 0] - ego_xy[..., 0], c.poses[..., 1] - ego_xy[..., 1])  # (P, K), NaN absent
    a_speed = np.nan_to_num(step_speeds(c.poses, c.start), nan=0.0)
    reach = (np.hypot(c.ego_boxes[c.pair_s, 0, 3], c.ego_boxes[c.pair_s, 0, 4])
             + np.hypot(c.boxes[:, 0, 3], c.boxes[:, 0, 4])) / 2
    bound = reach + (c.speed[c.pair_s].max(axis=1) + a_speed.max(axis=1)) * (deltas[-1] + 1) * DT_S + 1e-6
    with np.errstate(invalid="ignore"):
        keep = np.flatnonzero((gap <= bound[:, None]).any(axis=1))
    if not keep.size:
        return out
    ps = c.pair_s[keep]
    boxes = c.boxes[keep]  # (P, K, 5)
    p_count = keep.size
    j = np.arange(K)[:, None] + deltas[None]  # (K, D) the later step each look-ahead meets
    valid = j < K
    jc = np.minimum(j, K - 1)
    eb = c.ego_boxes[ps]  # (P, K, 5)
    shift = c.speed[ps][..., None] * (deltas * DT_S)[None, None]  # (P, K, D)
    px = eb[..., 0:1] + shift * np.cos(eb[..., 2:3])
    py = eb[..., 1:2] + shift * np.sin(eb[..., 2:3])
    ax, ay = boxes[:, jc, 0], boxes[:, jc, 1]  # (P, K, D)
    reach_ea = (np.hypot(eb[..., 3], eb[..., 4]) / 2)[..., None] + (np.hypot(boxes[:, 0, 3], boxes[:, 0, 4]) / 2)[:, None, None]
    with np.errstate(invalid="ignore"):
        close = ((ax - px) ** 2 + (ay - py) ** 2 <= (reach_ea + 1e-6) ** 2) & valid[None]
    pi, ki, di = np.nonzero(close)
    if not pi.size:
        return out
    proj = np.stack([px[pi, ki, di], py[pi, ki, di], eb[pi, ki, 2], eb[pi, ki, 3], eb[pi, ki, 4]], axis=-1)
    a = boxes[pi, jc[ki, di]]
    hit = boxes_overlap(proj, a)
    ego = c.ego[ps[pi], ki]
    bearing = wrap_angle(np.arctan2(a[:, 1] - ego[:, 1], a[:, 0] - ego[:, 0]) - ego[:, 2])
    if p.ttc_agents == "ahead":
        counts = np.abs(bearing) < np.radians(p.ahead_angle_deg)
    else:
        counts = np.abs(bearing) <= np.radians(p.behind_angle_deg)
    moving = c.speed[ps[pi], ki] >= p.ttc_min_ego_speed_mps
    bad = np.zeros((p_count, K), dtype=bool)
    behind = np.zeros((p_count, K), dtype=bool)
    sel = hit & moving
    bad[pi[sel & counts], ki[sel & counts]] = True
    behind[pi[sel & ~counts], ki[sel & ~counts]] = True
    ignored = np.concatenate([np.zeros((p_count, 1), dtype=bool), np.cumsum(behind, axis=1)[:, :-1] > 0], axis=1)
    violates = (bad & ~ignored).any(axis=1)
    np.minimum.at(out, ps[violates], 0.0)
    return out


def _progress(records: Sequence[SafetyRecord], ends: FloatArray, which: str = "expert_path") -> tuple[FloatArray, FloatArray]:
    """(S,) progress [m] of the plans' end points ``ends`` (S, 2) along the recorded path (``which="target_path"``:
    along the target's own rollout), and (S,) that path's own progress."""
    paths, flat = _reference_paths(records, which)
    pts = np.stack([ends, paths[:, -1]], axis=1)  # (S, 2, 2)
    s, _, _ = project_onto_paths(pts, paths)
    s = np.nan_to_num(s, nan=0.0)
    return np.maximum(s[:, 0], 0.0), np.where(flat, 0.0, np.maximum(s[:, 1], 0.0))


def _reference_paths(records: Sequence[SafetyRecord], which: str = "expert_path") -> tuple[FloatArray, BoolArray]:
    """(S, K+1, 2) the recorded (or target) paths (a straight 1 m along +x where it never moves) and (S,) which never move."""
    paths = np.stack([getattr(r, which) for r in records])  # (S, K+1, 2)
    length = np.hypot(*np.moveaxis(np.diff(paths, axis=1), -1, 0)).sum(axis=1)
    flat = length < 1e-3  # the expert never moves: progress straight ahead
    if flat.any():
        paths[flat] = np.linspace([0.0, 0.0], [1.0, 0.0], K + 1)[None]
    return paths, flat


def _target_differs(records: Sequence[SafetyRecord]) -> npt.NDArray[np.intp]:
    """Indices of the records whose target is a selected leaf's rollout: elsewhere the target path is the
    expert's (``prepare_safety`` gives both fields the same array), so its progress is the expert's."""
    return np.flatnonzero([r.target_path is not r.expert_path for r in records])


def _own_progress(records: Sequence[SafetyRecord], which: str = "expert_path") -> FloatArray:
    """(S,) the expert's (or target's) progress [m] along its own path (what :func:`_progress` returns second)."""
    paths, flat = _reference_paths(records, which)
    s, _, _ = project_onto_paths(paths[:, -1:], paths)
    s = np.nan_to_num(s, nan=0.0)
    return np.where(flat, 0.0, np.maximum(s[:, 0], 0.0))


@cache
def savgol_operator(n: int, window: int, order: int, deriv: int = 0, delta: float = DT_S) -> FloatArray:
    """(n, n) Savitzky-Golay smoothing / differentiating operator for series of ``n`` equally spaced
    samples, as ``scipy.signal.savgol_filter(..., mode="interp")`` applies it (which NAVSIM's comfort
    metrics call): each output is the ``deriv``-th derivative of the least-squares polynomial of degree
    ``order`` over a window of ``window`` samples - in the interior the window around the sample (for an
    even window: 3 samples before and 4 after, evaluated half a sample later, as scipy's kernel does),
    for the first and last ``window // 2`` samples the first / last window, evaluated at the sample.
    """
    w = min(window, n)
    half = w // 2
    out = np.zeros((n, n))
    for i in range(n):
        if i < half:
            start, at = 0, float(i)
        elif i >= n - half:
            start, at = n - w, float(i)
        else:
            start, at = (i - half, float(i)) if w % 2 else (i - half + 1, i + 0.5)
        t = (np.arange(start, start + w) - at) * delta  # sample times relative to the evaluation point
        vander = np.vander(t, order + 1, increasing=True)  # columns t^0 ... t^order
        coef = np.linalg.pinv(vander)  # (order+1, w): polynomial coefficients from the samples
        out[i, start:start + w] = math.factorial(deriv) * coef[deriv] if deriv <= order else 0.0
    return out


def savgol(y: FloatArray, window: int, order: int, deriv: int = 0) -> FloatArray:
    """Savitzky-Golay filter of series along the last axis (:func:`savgol_operator`), vectorised over the rest."""
    return y @ savgol_operator(y.shape[-1], window, order, deriv).T


def comfort(plans: TrackedPlans, b: ComfortBounds) -> BoolArray:
    """(S,) whether a tracked plan stays inside nuPlan's comfort bounds, each quantity filtered as NAVSIM's
    ``ego_is_comfortable`` does (Savitzky-Golay: accelerations over the whole horizon, jerk from
    8-sample-smoothed accelerations, yaw rate and acceleration over 5 samples), bounds exclusive."""
    n = plans.speed.shape[1]
    lon = np.round(savgol(plans.lon_accel, n, 2), 8)
    lat = np.round(savgol(plans.lat_accel, n, 2), 8)
    mag = np.hypot(plans.lon_accel, plans.lat_accel)
    jerk = np.round(savgol(np.round(savgol(mag, 8, 2), 8), n, 2, deriv=1), 8)
    lon_jerk = np.round(savgol(np.round(savgol(plans.lon_accel, 8, 2), 8), n, 2, deriv=1), 8)
    yaw = np.unwrap(plans.pose[..., 2], axis=-1)
    yaw_rate = np.round(savgol(yaw, 5, 2, deriv=1), 8)
    yaw_acc = np.round(savgol(yaw, 5, 3, deriv=2), 8)

    def inside(x: FloatArray, lo: float, hi: float) -> BoolArray:
        return ((x > lo) & (x < hi)).all(axis=-1)

    return (inside(lon, b.min_lon_accel_mps2, b.max_lon_accel_mps2)
            & inside(lat, -b.max_abs_lat_accel_mps2, b.max_abs_lat_accel_mps2)
            & inside(jerk, -b.max_abs_jerk_mps3, b.max_abs_jerk_mps3)
            & inside(lon_jerk, -b.max_abs_lon_jerk_mps3, b.max_abs_lon_jerk_mps3)
            & inside(yaw_rate, -b.max_abs_yaw_rate_rps, b.max_abs_yaw_rate_rps)
            & inside(yaw_acc, -b.max_abs_yaw_accel_rps2, b.max_abs_yaw_accel_rps2))


SCORE_KEYS = ("plan_contact", "mitigation", "pdm_nc", "pdm_ttc", "pdm_ep", "pdm_comfort", "pdm_score_no_dac")


def safety_scores(records: Sequence[SafetyRecord], waypoints: FloatArray, parsed: BoolArray, cfg: SafetyConfig,
                  idm: IDMParams, rule: FollowerRule) -> dict[str, FloatArray]:
    """Every safety score of S plans (``waypoints`` (S, 6, 2); ``parsed`` False: unreadable, scored 0).

    Returns:
        ``{key: (S,) array}``: the :data:`SCORE_KEYS` (NaN where undefined), ``plan_contact_log_replay``
        (the same contact test with every actor on its log, followers included), ``plan_contact_s``
        (first contact time, NaN none), ``plan_contact_actor_id``, ``impact_speed_mps``,
        ``ref_impact_speed_mps``, ``plan_progress_m`` / ``expert_progress_m`` (along the recorded path,
        for PDM's EP), ``plan_progress_target_m`` / ``target_progress_m`` (along the target's own rollout,
        for the reward's progress).
    """
    parsed = np.asarray(parsed, dtype=bool)
    readable = np.flatnonzero(parsed)
    # Only readable plans are judged: an unreadable one gets fixed scores (see _scores_chunk) and the
    # record's own references, whatever the contact test would say.
    out: dict[str, list[FloatArray]] = {}
    for start in range(0, readable.size, CHUNK):
        sel = readable[start:start + CHUNK].tolist()
        part = _scores_chunk([records[i] for i in sel], waypoints[sel], parsed[sel], cfg, idm, rule)
        for key, v in part.items():
            out.setdefault(key, []).append(v)
    s_count = len(records)
    res = {key: np.full(s_count, np.nan) for key in (*SCORE_KEYS, *_EXTRA_KEYS)}
    for key, parts in out.items():
        res[key][readable] = np.concatenate(parts)
    bad = np.flatnonzero(~parsed)
    if bad.size:
        unread = _unreadable_scores([records[i] for i in bad.tolist()])
        for key, v in unread.items():
            res[key][bad] = v
    return res


_EXTRA_KEYS = ("plan_contact_log_replay", "plan_contact_s", "plan_contact_actor_id", "impact_speed_mps",
               "ref_impact_speed_mps", "plan_progress_m", "expert_progress_m", "plan_progress_target_m", "target_progress_m")


def _unreadable_scores(records: Sequence[SafetyRecord]) -> dict[str, FloatArray]:
    """The scores of unreadable trajectories (no plan): contact, mitigation 0 where defined, PDM 0,
    no contact time / actor / impact speed / progress; the record's references as for any plan."""
    s_count = len(records)
    v_ref = np.array([r.ref_impact_speed for r in records])
    defined = np.array([r.accident for r in records], dtype=bool) & np.isfinite(v_ref) & (v_ref > 0)
    nan = np.full(s_count, np.nan)
    zero = np.zeros(s_count)
    expert_prog = _own_progress(records)
    target_prog = expert_prog.copy()
    other = _target_differs(records)
    if other.size:
        target_prog[other] = _own_progress([records[i] for i in other], "target_path")
    return {
        "plan_contact": np.ones(s_count), "plan_contact_log_replay": np.ones(s_count),
        "mitigation": np.where(defined, 0.0, np.nan),
        "pdm_nc": zero, "pdm_ttc": zero, "pdm_ep": zero, "pdm_comfort": zero, "pdm_score_no_dac": zero,
        "plan_contact_s": nan, "plan_contact_actor_id": nan, "impact_speed_mps": nan,
        "ref_impact_speed_mps": v_ref, "plan_progress_m": nan, "expert_progress_m": expert_prog,
        "plan_progress_target_m": nan, "target_progress_m": target_prog,
    }


def _scores_chunk(records: Sequence[SafetyRecord], waypoints: FloatArray, parsed: BoolArray, cfg: SafetyConfig,
                  idm: IDMParams, rule: FollowerRule) -> dict[str, FloatArray]:
    p = cfg.pdm
    v0 = np.array([r.v0 for r in records])
    plans = track_waypoints(waypoints, v0, cfg.heading_min_speed_mps)
    c = judge_plans(records, plans.pose, plans.speed, idm, rule, lookahead_s=p.ttc_horizon_s)
    mitigation, v_imp = mitigation_scores(records, c)
    nc = at_fault_nc(records, c, p)
    ttc = ttc_term(c, p)
    ends = c.ego[:, -1, :2]
    prog, prog_ref = _progress(records, ends)
    prog_t, prog_t_ref = prog.copy(), prog_ref.copy()
    other = _target_differs(records)
    if other.size:
        prog_t[other], prog_t_ref[other] = _progress([records[i] for i in other], ends[other], "target_path")
    ref = np.maximum(prog * (nc > 0), prog_ref)
    with np.errstate(invalid="ignore", divide="ignore"):
        ep = np.where(ref > p.progress_threshold_m, prog * (nc > 0) / ref, (nc > 0).astype(np.float64))
    comf = comfort(plans, p.comfort).astype(np.float64)
    wsum = p.weight_ttc + p.weight_progress + p.weight_comfort
    pdms = nc * (p.weight_ttc * ttc + p.weight_progress * ep + p.weight_comfort * comf) / wsum
    ids = np.array([r.ids[a] if a >= 0 else -1 for r, a in zip(records, c.first_actor.tolist(), strict=True)],
                   dtype=np.float64)
    bad = ~parsed
    res = {
        "plan_contact": (c.first_step >= 0).astype(np.float64),
        "plan_contact_log_replay": (c.first_step_log_replay >= 0).astype(np.float64),
        "mitigation": mitigation, "pdm_nc": nc, "pdm_ttc": ttc, "pdm_ep": ep, "pdm_comfort": comf,
        "pdm_score_no_dac": pdms,
        "plan_contact_s": np.where(c.first_step >= 0, (c.first_step + 1) * DT_S, np.nan),
        "plan_contact_actor_id": np.where(ids >= 0, ids, np.nan),
        "impact_speed_mps": v_imp,
        "ref_impact_speed_mps": np.array([r.ref_impact_speed for r in records]),
        "plan_progress_m": prog, "expert_progress_m": prog_ref,
        "plan_progress_target_m": prog_t, "target_progress_m": prog_t_ref,
    }
    # An unreadable trajectory is wrong in every safety score (it is no plan): contact, no mitigation, PDM 0.
    res["plan_contact"] = np.where(bad, 1.0, res["plan_contact"])
    res["plan_contact_log_replay"] = np.where(bad, 1.0, res["plan_contact_log_replay"])
    res["mitigation"] = np.where(bad & np.isfinite(mitigation), 0.0, mitigation)
    for key in ("pdm_nc", "pdm_ttc", "pdm_ep", "pdm_comfort", "pdm_score_no_dac"):
        res[key] = np.where(bad, 0.0, res[key])
    for key in ("plan_contact_s", "plan_contact_actor_id", "impact_speed_mps", "plan_progress_m", "plan_progress_target_m"):
        res[key] = np.where(bad, np.nan, res[key])
    return res
