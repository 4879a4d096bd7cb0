"""Counterfactual outcomes by contact along each rollout, with followers that react (IDM).

The default stage-4 test (``labeller=rollout``): an ego rollout (a leaf, or the expert's logged
future) is Unsafe iff the ego box, grown by ``margin_m`` on every side, touches an actor's box at
any instant within the horizon: the continuous test :func:`ccot.geometry.swept_contacts` on each
0.1 s step, from the poses at t (the ego at its pose at t, each actor at its state at t) to t + 0.1,
and so on to t + T_p, centres moving linearly and headings turning linearly within a step, so a
fast plan cannot pass through an actor between two steps. Its first contact time is the end of the
first step in contact (t + 0.1 s for a contact in the first step): the time to collision under the
rollout's own motion on the 0.1 s grid. Other actors replay their log (extended at constant velocity past the
recording), except the ego's *followers*, which respond to each rollout with IDM along their own
logged path (``reactive=idm``; ``reactive=none`` keeps them on their log too).

A follower is a vehicle (not a static prop), present at t, whose own logged path over the horizon
(extended straight) passes the ego's position at t within ``follower.lateral_m`` of its centre line,
heading the same way within ``follower.heading_deg``, with the ego ahead of it along that path by at
most ``follower.max_gap_m`` (bumper to bumper): a vehicle behind the ego in its lane. Under a
rollout, the ego is a follower's leader at each step where the ego lies on the follower's path in
the same sense (the same two tolerances) and ahead of it; elsewhere the follower's road is free.
Its desired speed is its logged speed at each step; braking is bounded and it never reverses,
never exceeds its logged speed and never leaves its logged path (:mod:`ccot.idm`).

Everything here is computed in the ego frame at t and rounded to 4 decimals *before* the contact
test, so a record's own rounded rollouts (with the ego at the origin and the actors at
``state_t`` at t) reproduce its outcomes exactly.

One implementation serves every caller: :func:`judge_plans` judges many independent ego plans,
each against its own actors (:class:`PlanActors`), as one vectorised pass over the (plan, actor)
pairs that can come near; the labeller (:func:`rollout_outcomes`: the 9 leaves and the expert of
many windows), the evaluator's safety scores (a model's or a baseline's plan against a record's
actors, :func:`record_plan_actors`) and the closed loop's followers all go through it, so a plan is
judged exactly as a leaf is.
"""

from __future__ import annotations

import functools
import itertools
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from pydantic import Field
from pydantic.dataclasses import dataclass as pydantic_dataclass

from ccot.config import STRICT_CONFIG
from ccot.constants import DT_S, ROLLOUT_STEPS
from ccot.geometry import (
    follow_paths,
    interpolate_poses,
    project_onto_paths,
    searchsorted_rows,
    swept_contacts,
    wrap_angle,
    xy_bounds,
)
from ccot.idm import IDMParams, follow_leaders

FloatArray = npt.NDArray[np.float64]
ROUND_DECIMALS = 4  # rollouts in the records carry 4 decimals; the contact test uses exactly those


@pydantic_dataclass(frozen=True, config=STRICT_CONFIG)
class FollowerRule:
    lateral_m: float = Field(1.75, gt=0)  # [m] the ego lies within this of the actor's path centre line (its lane)
    heading_deg: float = Field(30.0, gt=0, le=90)  # [deg] and heads the same way within this
    max_gap_m: float = Field(50.0, gt=0)  # [m] and is at most this far ahead along it (bumper to bumper)


class RolloutConfig(Protocol):
    """What the contact test reads (``ccot.labels.labeller.LabellerConfig`` has it)."""

    margin_m: float  # [m] the ego box grows by this on every side for the contact test
    reactive: str  # idm: followers respond to each rollout | none: every actor replays its log
    idm: IDMParams
    follower: FollowerRule


# ----------------------------------------------------------------------------------------------
# The contact test of many plans


@dataclass
class PlanActors:
    """What one plan is judged against: the ego's box and the actors, ego frame at t, steps 0 ... K."""

    ego_size: FloatArray  # (2,) [m] length, width as the record stores them (4 decimals)
    margin_m: float  # [m] the ego box grows by this on every side
    reactive: bool  # the followers react with IDM (labels.safety.reactive == "idm")
    actors: FloatArray  # (N, K+1, 3) the state at t, then the log replay (NaN where unknown)
    actor_speed: FloatArray  # (N, K+1) [m/s] logged speeds (needed for the followers only, NaN elsewhere)
    sizes: FloatArray  # (N, 2) [m]
    follower: npt.NDArray[np.bool_]  # (N,) follows the ego in its lane (see the module docstring)


@dataclass
class PlanContacts:
    """Contacts of S plans with their actors, steps 1 ... K (t + 0.1 ... t + T_p).

    Step k is the interval from the poses at step k - 1 to those at step k (step 1 starts at the
    poses at t: the ego at its own pose at t, each actor at its state at t); a pair is in contact
    in a step when the boxes touch at any instant of it (:func:`ccot.geometry.swept_contacts`).

    Only (plan, actor) *pairs* that can come near the plan are kept (an actor whose log replay
    stays farther than both boxes' reach, plus an optional look-ahead, from the plan's bounding box
    cannot touch it; followers always take part); pair arrays are flat, ``pair_s`` / ``pair_n``
    index plan and actor.
    """

    ego: FloatArray  # (S, K, 3) rounded ego poses
    ego_boxes: FloatArray  # (S, K, 5) grown by each plan's margin
    speed: FloatArray  # (S, K) [m/s] ego speed over the step ending at each pose
    pair_s: npt.NDArray[np.int64]  # (P,)
    pair_n: npt.NDArray[np.int64]  # (P,)
    poses: FloatArray  # (P, K, 3) rounded actor poses, followers as they react (NaN: absent)
    boxes: FloatArray  # (P, K, 5)
    start: FloatArray  # (P, 3) actor pose at t (NaN: absent)
    reacting: npt.NDArray[np.bool_]  # (P,) the pair's actor is a follower reacting by IDM
    hit: npt.NDArray[np.bool_]  # (P, K) grown ego box touches the actor box within the step ending at pose k
    first_step: npt.NDArray[np.int64]  # (S,) first step in contact, -1 none
    first_actor: npt.NDArray[np.int64]  # (S,) actor touched first (lowest index at that step), -1 none
    first_step_log_replay: npt.NDArray[np.int64]  # (S,) the same with every actor on its log
    ego_start: FloatArray  # (S, 3) rounded ego pose at t (the origin for every plan from t)
    contact_at: FloatArray  # (P, K) where in each contact step the contact is classified (NaN: none),
    # as a fraction of the step: 0 overlapping at its start, 1 at its end, else the first touch between

    def contact_poses(self, pair: npt.NDArray[np.int64], step: npt.NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """Ego box and actor box ((n, 5) each) of pairs ``pair`` where their contact in ``step`` is
        classified (``contact_at``): the step's end poses when they overlap there (nuPlan classifies
        a collision at the first step in overlap), else the poses at the first touch within it."""
        s_i = self.pair_s[pair]
        f = self.contact_at[pair, step][:, None]
        ego_prev = np.where(step[:, None] > 0, self.ego[s_i, np.maximum(step - 1, 0)], self.ego_start[s_i])
        act_prev = np.where(step[:, None] > 0, self.poses[pair, np.maximum(step - 1, 0)], np.round(self.start[pair], ROUND_DECIMALS))
        ego_end, act_end = self.ego[s_i, step], self.poses[pair, step]

        ego = np.where(f >= 1.0, ego_end, interpolate_poses(ego_prev, ego_end, f))
        act = np.where(f >= 1.0, act_end, interpolate_poses(act_prev, act_end, f))
        return (np.concatenate([ego, self.ego_boxes[s_i, step, 3:]], axis=-1),
                np.concatenate([act, self.boxes[pair, step, 3:]], axis=-1))


def _first_contacts(hit: npt.NDArray[np.bool_], ps: npt.NDArray[np.int64], pn: npt.NDArray[np.int64],
                    s_count: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Per plan, the earliest step in contact and the lowest actor index touching at it (-1 none)."""
    first = np.full(s_count, -1, dtype=np.int64)
    first_actor = np.full(s_count, -1, dtype=np.int64)
    touched = hit.any(axis=1)
    if touched.any():
        step = np.argmax(hit, axis=1)
        t = np.flatnonzero(touched)
        t = t[np.lexsort((pn[t], step[t], ps[t]))]
        lead = np.concatenate([[True], ps[t][1:] != ps[t][:-1]])
        first[ps[t][lead]] = step[t][lead]
        first_actor[ps[t][lead]] = pn[t][lead]
    return first, first_actor


def plan_paths(ego_xy: FloatArray) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray, FloatArray]:
    """Per plan, the path it runs along: its own points with repeated ones dropped (a plan that
    never moves: its point and one 1 m along +x), padded far away; their cumulative arc lengths
    (padding repeats the last); the number of real vertices; and the arc length of every plan point.

    Returns:
        (vertices (S, K+1, 2), n_vertices (S,), vertex arc lengths (S, K+1), point arc lengths (S, K+1)).
    """
    s_count, k1 = ego_xy.shape[:2]
    step = np.hypot(*np.moveaxis(np.diff(ego_xy, axis=1), -1, 0))  # (S, K)
    arc = np.concatenate([np.zeros((s_count, 1)), np.cumsum(step, axis=1)], axis=1)
    keep = np.concatenate([np.ones((s_count, 1), dtype=bool), step > 1e-6], axis=1)
    order = np.argsort(~keep, axis=1, kind="stable")  # kept points first, in order
    n_keep = keep.sum(axis=1)
    verts = np.take_along_axis(ego_xy, order[..., None], axis=1)
    single = n_keep < 2
    if single.any():
        verts[single, 1] = verts[single, 0] + np.array([1.0, 0.0])
        n_keep = np.where(single, 2, n_keep)
    slot = np.arange(k1)[None]
    real = slot < n_keep[:, None]
    verts = np.where(real[..., None], verts, 1e9)  # never nearest, never gathered
    seg = np.hypot(*np.moveaxis(np.diff(verts, axis=1), -1, 0))
    cum = np.concatenate([np.zeros((s_count, 1)), np.cumsum(np.where(real[:, 1:], seg, 0.0), axis=1)], axis=1)
    return verts, n_keep, cum, arc


def react(ego: FloatArray, ego_v: FloatArray, path: FloatArray, speed: FloatArray, half: FloatArray,
          idm: IDMParams, rule: FollowerRule) -> FloatArray:
    """IDM followers behind P ego plans, one follower per row: (P, K, 3) poses at steps 1 ... K.

    The ego leads at each step where it lies on the follower's logged path (``path``, extended
    straight) within ``rule``'s tolerances and heads the same way: the plan's own path vertices are
    projected onto the follower's path once and each plan point is placed by its arc length.

    Args:
        ego: (P, K+1, 3) the plans from t; ego_v: (P, K+1) their speeds [m/s].
        path: (P, K+1, 3) each follower's log replay from t; speed: (P, K+1) its logged speeds.
        half: (P,) half the ego's length plus half the follower's [m].
    """
    verts, n_keep, cum, arc = plan_paths(ego[..., :2])
    vs, vlat, vtan = project_onto_paths(verts, path[..., :2])  # (P, V)
    a = arc[:, :-1]  # (P, K): the leader at steps 0 ... K-1 moves the follower over the next step
    idx = np.minimum(searchsorted_rows(cum, a), np.maximum(n_keep - 2, 0)[:, None])
    j1 = np.minimum(idx + 1, cum.shape[1] - 1)
    rows = np.arange(idx.shape[0])[:, None]
    c0, c1 = cum[rows, idx], cum[rows, j1]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.clip(np.where(c1 > c0, (a - c0) / (c1 - c0), 0.0), 0.0, 1.0)

    def at(values: FloatArray, k: npt.NDArray[np.int64]) -> FloatArray:
        return values[rows, k]

    s = at(vs, idx) + frac * (at(vs, j1) - at(vs, idx))
    lat = at(vlat, idx) + frac * (at(vlat, j1) - at(vlat, idx))
    tangent = at(vtan, idx) + frac * wrap_angle(at(vtan, j1) - at(vtan, idx))
    dyaw = wrap_angle(ego[:, :-1, 2] - tangent)
    with np.errstate(invalid="ignore"):
        on_path = (np.abs(lat) <= rule.lateral_m) & (np.abs(dyaw) <= np.radians(rule.heading_deg))
    lead_s = np.where(on_path, s, np.nan)[:, None]  # (P, 1, K)
    lead_v = (ego_v[:, :-1] * np.cos(dyaw))[:, None]
    p_count = ego.shape[0]
    s_f, _ = follow_leaders(np.zeros((p_count, 1)), speed[:, :1], speed[:, None, :-1], lead_s, np.nan_to_num(lead_v),
                            half[:, None], idm)
    xy, yaw = follow_paths(path[..., :2], path[..., 2], s_f)  # (P, 1, K, 2), (P, 1, K)
    return np.concatenate([xy, yaw[..., None]], axis=-1)[:, 0]


def step_speeds(poses: FloatArray, start: FloatArray) -> FloatArray:
    """(..., K) speed over the step ending at each pose [m/s]: |p_k - p_{k-1}| / dt, p_{-1} = ``start``."""
    prev = np.concatenate([start[..., None, :2], poses[..., :-1, :2]], axis=-2)
    d = poses[..., :2] - prev
    return np.hypot(d[..., 0], d[..., 1]) / DT_S


def judge_plans(plans: Sequence[PlanActors], pose: FloatArray, speed: FloatArray, idm: IDMParams,
                rule: FollowerRule, lookahead_s: float = 0.0) -> PlanContacts:
    """The contact test of S plans, plan s (``pose[s]`` (K+1, 3) from t, ``speed[s]`` (K+1,)) against
    ``plans[s]``'s actors, with the followers reacting to it (see the module docstring).

    Args:
        lookahead_s: keep the pairs within this look-ahead at the plan's top speed beyond the
            contact reach (the evaluator's TTC term looks that far ahead of each pose).
    """
    s_count = len(plans)
    rnd = ROUND_DECIMALS
    k = pose.shape[1] - 1
    ego_full = np.round(pose, rnd)  # (S, K+1, 3) from the pose at t
    ego_r = ego_full[:, 1:]
    ego_size = np.stack([p.ego_size for p in plans]) if s_count else np.zeros((0, 2))
    margin = np.array([p.margin_m for p in plans], dtype=np.float64)
    ego_boxes = np.concatenate([ego_r, np.broadcast_to((ego_size + 2.0 * margin[:, None])[:, None], (s_count, k, 2))], -1)
    v_ego = step_speeds(ego_r, np.zeros((s_count, 3)))
    lo, hi = xy_bounds(ego_full)  # a sweep stays inside its poses' box
    reach = np.hypot(ego_boxes[:, 0, 3], ego_boxes[:, 0, 4]) / 2 + v_ego.max(axis=1, initial=0.0) * lookahead_s
    counts = np.array([p.sizes.shape[0] for p in plans], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    if counts.sum():
        # Each distinct actor block once (the labeller judges ten plans against one window's actors).
        blocks: dict[int, int] = {}
        for p in plans:
            blocks.setdefault(id(p), len(blocks))
        uniq = list({id(p): p for p in plans}.values())
        flat = {name: np.concatenate([getattr(p, name) for p in uniq]) for name in ("actors", "sizes", "follower", "actor_speed")}
        uniq_off = np.concatenate([[0], np.cumsum([p.sizes.shape[0] for p in uniq])[:-1]]).astype(np.int64)
        rec_of = np.repeat(np.arange(s_count), counts)
        src = np.concatenate([uniq_off[blocks[id(p)]] + np.arange(p.sizes.shape[0]) for p in plans])
        sizes_all = flat["sizes"][src]
        m = reach[rec_of] + np.hypot(sizes_all[:, 0], sizes_all[:, 1]) / 2
        # the state at t and the log replay the contact test sees; an actor never seen: inf, never near
        lo_u, hi_u = xy_bounds(np.round(flat["actors"][..., :2], rnd), skip_nan=True, never=np.inf)
        (x_lo_u, y_lo_u), (x_hi_u, y_hi_u) = lo_u.T, hi_u.T
        x_lo, y_lo, x_hi, y_hi = x_lo_u[src], y_lo_u[src], x_hi_u[src], y_hi_u[src]
        near = ((x_hi >= lo[rec_of, 0] - m) & (x_lo <= hi[rec_of, 0] + m)
                & (y_hi >= lo[rec_of, 1] - m) & (y_lo <= hi[rec_of, 1] + m))
        reactive_plan = np.array([p.reactive for p in plans], dtype=bool)[rec_of]
        reacting_all = reactive_plan & flat["follower"][src]
        q = np.flatnonzero(near | reacting_all)  # followers always take part
        ps = rec_of[q]
        pn = q - offsets[ps]
        raw, sizes, reacting, fspeed = flat["actors"][src[q]], sizes_all[q], reacting_all[q], flat["actor_speed"][src[q]]
    else:
        ps = pn = np.zeros(0, dtype=np.int64)
        raw, sizes = np.zeros((0, k + 1, 3)), np.zeros((0, 2))
        reacting, fspeed = np.zeros(0, dtype=bool), np.zeros((0, k + 1))
    p_count = ps.size
    log_poses = np.round(raw[:, 1:], rnd)
    poses = log_poses.copy()
    if reacting.any():
        f = np.flatnonzero(reacting)
        half = (ego_size[ps[f], 0] + sizes[f, 0]) / 2
        poses[f] = np.round(react(pose[ps[f]], speed[ps[f]], raw[f], fspeed[f], half, idm, rule), rnd)
    boxes = np.concatenate([poses, np.broadcast_to(sizes[:, None], (p_count, k, 2))], axis=-1)
    start_boxes = np.concatenate([np.round(raw[:, :1], rnd), sizes[:, None]], axis=-1)  # (P, 1, 5) at t
    ego_path = np.concatenate([ego_full, np.broadcast_to(ego_boxes[:, :1, 3:], (s_count, k + 1, 2))], axis=-1)[ps]
    hit, contact_at = swept_contacts(ego_path, np.concatenate([start_boxes, boxes], axis=1))  # (P, K)
    first, first_actor = _first_contacts(hit, ps, pn, s_count)
    if reacting.any():
        hit_log = hit.copy()
        f = np.flatnonzero(reacting)
        log_boxes = np.concatenate([start_boxes[f], np.concatenate([log_poses[f], boxes[f, :, 3:]], axis=-1)], axis=1)
        hit_log[f] = swept_contacts(ego_path[f], log_boxes)[0]
        first_log, _ = _first_contacts(hit_log, ps, pn, s_count)
    else:
        first_log = first
    return PlanContacts(ego=ego_r, ego_boxes=ego_boxes, speed=v_ego, pair_s=ps, pair_n=pn, poses=poses, boxes=boxes,
                        start=raw[:, 0], reacting=reacting, hit=hit, first_step=first, first_actor=first_actor,
                        first_step_log_replay=first_log, ego_start=ego_full[:, 0], contact_at=contact_at)


# ----------------------------------------------------------------------------------------------
# The labeller's use: the leaves and the expert of many windows


@dataclass
class WindowRollouts:
    """One window's stage-4 inputs, ego frame at t, steps 0 ... K (t ... t + T_p).

    ``R`` ego rollouts (the 9 leaves, then the expert), ``N`` counted actors.
    """

    ego: FloatArray  # (R, K+1, 3) x, y, yaw
    ego_speed: FloatArray  # (R, K+1) [m/s]
    ego_size: FloatArray  # (2,) [m] length, width as the record stores them (4 decimals)
    actors: FloatArray  # (N, K+1, 3) log replay, NaN before an actor appears
    actor_speed: FloatArray  # (N, K+1) [m/s]
    actor_size: FloatArray  # (N, 2) [m] as the record stores them
    movable: npt.NDArray[np.bool_]  # (N,) vehicles, no static prop, present at t: may follow the ego


@dataclass
class RolloutOutcomes:
    """One window's rollouts and their contacts, ego frame at t, steps 1 ... K (t + 0.1 ... t + T_p)."""

    ego: FloatArray  # (R, K, 3) x, y, yaw, rounded
    actors: FloatArray  # (N, K, 3) log replay, rounded, NaN before an actor appears
    followers: npt.NDArray[np.int64]  # (F,) indices into the actors
    reactive: FloatArray  # (R, F, K, 3) the followers under each rollout, rounded (F = 0 with reactive=none)
    contact_step: npt.NDArray[np.int64]  # (R,) first step in contact (0: from t to t + 0.1 s), -1 none
    contact_actor: npt.NDArray[np.int64]  # (R,) actor index touched first, -1 none
    contact_step_log_replay: npt.NDArray[np.int64]  # (R,) the same with every actor on its log

    @property
    def safe(self) -> npt.NDArray[np.bool_]:
        return self.contact_step < 0

    def first_contact_s(self, dt: float = DT_S) -> FloatArray:
        """(R,) first contact time after t [s]: the end of the first step in contact, inf where none."""
        return np.where(self.contact_step >= 0, (self.contact_step + 1) * dt, np.inf)

    def reactive_differs(self) -> npt.NDArray[np.bool_]:
        """(R, F) whether a follower's motion under a rollout differs from its log replay."""
        if not self.followers.size:
            return np.zeros((self.ego.shape[0], 0), dtype=bool)
        log = self.actors[self.followers][None]
        return np.any(np.abs(self.reactive - log) > 0.5 * 10.0**-ROUND_DECIMALS, axis=(2, 3))


def find_followers(paths_xy: FloatArray, half_lengths: FloatArray, rule: FollowerRule) -> npt.NDArray[np.bool_]:
    """Which candidate actors follow the ego (ego at the origin heading +x, see the module docstring).

    Args:
        paths_xy: (C, K+1, 2) each candidate's log replay from t, ego frame at t.
        half_lengths: (C,) half the ego's length plus half the candidate's [m].
    """
    if not paths_xy.shape[0]:
        return np.zeros(0, dtype=bool)
    s, lat, tangent = project_onto_paths(np.zeros((paths_xy.shape[0], 1, 2)), paths_xy)
    s, lat, tangent = s[:, 0], lat[:, 0], tangent[:, 0]
    with np.errstate(invalid="ignore"):
        return ((s > 0) & (np.abs(lat) <= rule.lateral_m)
                & (np.abs(wrap_angle(-tangent)) <= np.radians(rule.heading_deg)) & (s - half_lengths <= rule.max_gap_m))


def window_followers(windows: Sequence[WindowRollouts], rule: FollowerRule) -> list[npt.NDArray[np.bool_]]:
    """Per window, (N,) which actors follow the ego: one :func:`find_followers` pass for all windows."""
    out = [np.zeros(w.actor_size.shape[0], dtype=bool) for w in windows]
    cand = [(wi, int(n)) for wi, w in enumerate(windows) for n in np.flatnonzero(
        w.movable & (w.actors[:, 0, 0] < 0)
        & (np.hypot(w.actors[:, 0, 0], w.actors[:, 0, 1]) <= rule.max_gap_m + rule.lateral_m
           + (w.ego_size[0] + w.actor_size[:, 0]) / 2))]
    if cand:
        half = np.array([(windows[wi].ego_size[0] + windows[wi].actor_size[n, 0]) / 2 for wi, n in cand])
        follows = find_followers(np.stack([windows[wi].actors[n, :, :2] for wi, n in cand]), half, rule)
        for (wi, n), f in zip(cand, follows, strict=True):
            out[wi][n] = f
    return out


def rollout_outcomes(windows: Sequence[WindowRollouts], cfg: RolloutConfig) -> list[RolloutOutcomes]:
    """Contacts of every ego rollout of many windows with their actors (log replay, followers reacting)."""
    reactive = cfg.reactive == "idm"
    followers = window_followers(windows, cfg.follower) if reactive else [
        np.zeros(w.actor_size.shape[0], dtype=bool) for w in windows]
    blocks = [PlanActors(w.ego_size, cfg.margin_m, reactive, w.actors, w.actor_speed, w.actor_size, f)
              for w, f in zip(windows, followers, strict=True)]
    r_count = {w.ego.shape[0] for w in windows}
    if len(r_count) > 1:
        raise ValueError(f"rollout_outcomes: every window needs the same number of rollouts, got {sorted(r_count)}")
    r = r_count.pop() if windows else 0
    plans = [b for b in blocks for _ in range(r)]
    pose = np.concatenate([w.ego for w in windows]) if windows else np.zeros((0, ROLLOUT_STEPS + 1, 3))
    speed = np.concatenate([w.ego_speed for w in windows]) if windows else np.zeros((0, ROLLOUT_STEPS + 1))
    c = judge_plans(plans, pose, speed, cfg.idm, cfg.follower)
    k = pose.shape[1] - 1
    out = []
    for wi, w in enumerate(windows):
        sl = slice(wi * r, (wi + 1) * r)
        fol = np.flatnonzero(followers[wi])
        reactive_poses = np.zeros((r, fol.size, k, 3))
        if fol.size:
            sel = np.flatnonzero((c.pair_s >= wi * r) & (c.pair_s < (wi + 1) * r) & c.reacting)
            col = {int(n): j for j, n in enumerate(fol)}
            for q in sel:
                reactive_poses[c.pair_s[q] - wi * r, col[int(c.pair_n[q])]] = c.poses[q]
        out.append(RolloutOutcomes(
            ego=c.ego[sl], actors=np.round(w.actors[:, 1:], ROUND_DECIMALS), followers=fol.astype(np.int64),
            reactive=reactive_poses, contact_step=c.first_step[sl], contact_actor=c.first_actor[sl],
            contact_step_log_replay=c.first_step_log_replay[sl]))
    return out


# ----------------------------------------------------------------------------------------------
# Any plan against a record's actors


def nested_floats(values: list, shape: tuple[int, ...]) -> FloatArray:
    """A JSON nested list of numbers as an array of ``shape`` (``null`` -> NaN).

    The fast path packs the flattened numbers straight into the array (``struct``: about a third
    fewer instructions per number than ``np.fromiter``); anything it refuses (a ``null``, a string,
    a list of another shape) goes through numpy's conversion, which gives the values and the errors.
    """
    count = math.prod(shape)
    out = np.empty(count)
    try:
        _packer(count).pack_into(out, 0, *_chain(values, len(shape) - 1))
    except Exception:  # noqa: BLE001 - numpy's conversion below decides (and words the error)
        return _numpy_floats(values, shape)
    return out.reshape(shape)


@functools.lru_cache(maxsize=512)
def _packer(count: int) -> struct.Struct:
    return struct.Struct(f"{count}d")  # native doubles: numpy's float64 layout


def _numpy_floats(values: list, shape: tuple[int, ...]) -> FloatArray:
    """:func:`nested_floats` by numpy: the flat iteration first, numpy's nested conversion where a ``null`` is met."""
    try:
        flat = np.fromiter(_chain(values, len(shape) - 1), dtype=np.float64)
    except TypeError:
        return np.array(values, dtype=np.float64).reshape(shape)
    return flat.reshape(shape)  # a list of another shape raises ValueError


def _chain(values: list, depth: int):
    it = values
    for _ in range(depth):
        it = itertools.chain.from_iterable(it)
    return it


def record_plan_actors(labels: Mapping[str, Any]) -> PlanActors:
    """What a record's plans are judged against, rebuilt from the record alone.

    Every counted actor's state at t and log replay (``labels.actors_future[].state_t`` /
    ``.rollout``), the followers the labeller found, with their logged speeds (``.speeds``), the
    ego box and the labeller's margin and agents (``labels.safety``): :func:`judge_plans` then
    judges a model's or a baseline's plan exactly as the labeller judged the record's leaves.

    Raises:
        KeyError: the record lacks the rollout blocks (built by a ccot before labeller 2.3 with labeller=cv_ttc,
            or before 0.2): rebuild it.
    """
    safety = labels["safety"]
    if safety.get("margin_m") is None:  # cv_ttc records of labeller < 2.3 carried no contact test
        raise KeyError(f"labels.safety has no contact test (mode {safety.get('mode')!r}, labeller "
                       f"{labels.get('labeller_version')}): judging a plan needs the rollout blocks every labeller "
                       "writes since labeller 2.3; rebuild the dataset with `ccot build`")
    counted = [a for a in labels["actors_future"] if a.get("counted", True)]
    n, k = len(counted), ROLLOUT_STEPS
    actors = np.empty((n, k + 1, 3))
    speed = np.full((n, k + 1), np.nan)
    if n:
        actors[:, 1:] = nested_floats([a["rollout"] for a in counted], (n, k, 3))
        state = np.array([a.get("state_t") or [np.nan] * 4 for a in counted], dtype=np.float64).reshape(n, 4)
        actors[:, 0] = state[:, :3]
        speed[:, 0] = state[:, 3]
        for j, a in enumerate(counted):
            if a.get("follower"):
                speed[j] = a["speeds"]
    return PlanActors(
        ego_size=np.asarray(labels["ego_size_m"][:2], dtype=np.float64).reshape(2), margin_m=float(safety["margin_m"]),
        reactive=safety.get("reactive") == "idm", actors=actors, actor_speed=speed,
        sizes=np.array([a["size_m"][:2] for a in counted], dtype=np.float64).reshape(n, 2),
        follower=np.array([bool(a.get("follower")) for a in counted], dtype=bool))
