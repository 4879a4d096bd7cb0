"""Counterfactual outcomes by contact along each rollout, with followers that react (IDM).

The default stage-4 test (``labeller=rollout``): an ego rollout (a leaf, or the expert's logged
future) is Unsafe iff the ego box, grown by ``margin_m`` on every side, overlaps an actor's box at
the same 0.1 s step within the horizon; its first contact time is the time to collision under the
rollout's own motion. Other actors replay their log (extended at constant velocity past the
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
test, so a record's own rounded rollouts reproduce its outcomes exactly. Many windows are judged
in one call (:func:`rollout_outcomes`): the followers' search, the leader projections, the IDM
steps and the contact tests are each one vectorised pass over all of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
from pydantic import Field
from pydantic.dataclasses import dataclass as pydantic_dataclass

from ccot.config import STRICT_CONFIG
from ccot.constants import DT_S
from ccot.geometry import (
    contact_steps,
    follow_paths,
    grow_boxes,
    project_onto_paths,
    searchsorted_rows,
    wrap_angle,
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


@dataclass
class WindowRollouts:
    """One window's stage-4 inputs, ego frame at t, steps 0 ... K (t ... t + T_p).

    ``R`` ego rollouts (the 9 leaves, then the expert), ``N`` counted actors.
    """

    ego: FloatArray  # (R, K+1, 3) x, y, yaw
    ego_speed: FloatArray  # (R, K+1) [m/s]
    ego_size: FloatArray  # (2,) [m] length, width as the record stores them (4 decimals)
    ego_path: FloatArray  # (V, 2) the path every ego rollout runs along (vertices, extended to the farthest)
    ego_arc: FloatArray  # (R, K+1) [m] arc length of each rollout point along ``ego_path``
    actors: FloatArray  # (N, K+1, 3) log replay, NaN before an actor appears
    actor_speed: FloatArray  # (N, K+1) [m/s]
    actor_size: FloatArray  # (N, 2) [m] as the record stores them
    movable: npt.NDArray[np.bool_]  # (N,) vehicles, no static prop, present at t: may follow the ego
    followers: npt.NDArray[np.int64] | None = None  # (F,) known followers (from a record); None: find them


@dataclass
class RolloutOutcomes:
    """One window's rollouts and their contacts, ego frame at t, steps 1 ... K (t + 0.1 ... t + T_p)."""

    ego: FloatArray  # (R, K, 3) x, y, yaw, rounded
    actors: FloatArray  # (N, K, 3) log replay, rounded, NaN before an actor appears
    followers: npt.NDArray[np.int64]  # (F,) indices into the actors
    reactive: FloatArray  # (R, F, K, 3) the followers under each rollout, rounded (F = 0 with reactive=none)
    contact_step: npt.NDArray[np.int64]  # (R,) first step index (0 = t + 0.1 s) in contact, -1 none
    contact_actor: npt.NDArray[np.int64]  # (R,) actor index touched first, -1 none
    contact_step_log_replay: npt.NDArray[np.int64]  # (R,) the same with every actor on its log

    @property
    def safe(self) -> npt.NDArray[np.bool_]:
        return self.contact_step < 0

    def first_contact_s(self, dt: float = DT_S) -> FloatArray:
        """(R,) first contact time after t [s], inf where none."""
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


def _react(windows: Sequence[WindowRollouts], rows: list[tuple[int, int]], half: FloatArray,
           cfg: RolloutConfig) -> FloatArray:
    """IDM rollouts of every (window, follower) row behind every ego rollout: (P, R, K, 3) poses.

    Every ego rollout runs along one path, so the leader's place on a follower's path is found by
    projecting that path's vertices once and interpolating by arc length (exact between vertices
    up to where the projection changes segment, far below a centimetre at 10 Hz sampling).
    """
    p_count = len(rows)
    ego = np.stack([windows[w].ego for w, _ in rows])  # (P, R, K+1, 3)
    ego_v = np.stack([windows[w].ego_speed for w, _ in rows])  # (P, R, K+1)
    path_f = np.stack([windows[w].actors[n] for w, n in rows])  # (P, K+1, 3) the follower's log replay
    speed = np.stack([windows[w].actor_speed[n] for w, n in rows])  # (P, K+1)
    _, r_count, k1 = ego_v.shape
    v_max = max(windows[w].ego_path.shape[0] for w, _ in rows)
    vertices = np.full((p_count, v_max, 2), 1e9)  # padding far away: never nearest, never gathered
    cum = np.empty((p_count, v_max))  # arc length of each vertex along the ego's path (padding: the last)
    for p, (w, _) in enumerate(rows):
        path = windows[w].ego_path
        vertices[p, : path.shape[0]] = path
        cum[p, : path.shape[0]] = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
        cum[p, path.shape[0]:] = cum[p, path.shape[0] - 1]
    vs, vlat, vtan = project_onto_paths(vertices, path_f[..., :2])  # (P, V)
    arc = np.stack([windows[w].ego_arc for w, _ in rows])[:, :, :-1]  # (P, R, K)
    n_vert = np.array([windows[w].ego_path.shape[0] for w, _ in rows])
    idx = np.minimum(searchsorted_rows(cum, arc), np.maximum(n_vert - 2, 0)[:, None, None])
    rows_i = np.arange(p_count)[:, None, None]
    j1 = np.minimum(idx + 1, v_max - 1)
    c0, c1 = cum[rows_i, idx], cum[rows_i, j1]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.clip(np.where(c1 > c0, (arc - c0) / (c1 - c0), 0.0), 0.0, 1.0)
    s = vs[rows_i, idx] + frac * (vs[rows_i, j1] - vs[rows_i, idx])
    lat = vlat[rows_i, idx] + frac * (vlat[rows_i, j1] - vlat[rows_i, idx])
    tangent = vtan[rows_i, idx] + frac * wrap_angle(vtan[rows_i, j1] - vtan[rows_i, idx])
    dyaw = wrap_angle(ego[:, :, :-1, 2] - tangent)
    with np.errstate(invalid="ignore"):
        on_path = (np.abs(lat) <= cfg.follower.lateral_m) & (np.abs(dyaw) <= np.radians(cfg.follower.heading_deg))
    lead_s = np.where(on_path, s, np.nan)
    lead_v = ego_v[:, :, :-1] * np.cos(dyaw)
    desired = np.broadcast_to(speed[:, None, :-1], lead_s.shape)
    s_f, _ = follow_leaders(np.zeros((p_count, r_count)), np.broadcast_to(speed[:, :1], (p_count, r_count)), desired,
                            lead_s, np.nan_to_num(lead_v), np.broadcast_to(half[:, None], (p_count, r_count)), cfg.idm)
    xy, yaw = follow_paths(path_f[..., :2], path_f[..., 2], s_f)  # (P, R, K, 2), (P, R, K)
    return np.concatenate([xy, yaw[..., None]], axis=-1)


def rollout_outcomes(windows: Sequence[WindowRollouts], cfg: RolloutConfig) -> list[RolloutOutcomes]:
    """Contacts of every ego rollout with the actors (log replay, followers reacting), for many windows."""
    rnd = ROUND_DECIMALS
    ego = [np.round(w.ego[:, 1:], rnd) for w in windows]
    actors = [np.round(w.actors[:, 1:], rnd) for w in windows]
    # Followers of all windows in one pass (every log replay has K+1 points).
    rows: list[tuple[int, int]] = []
    if cfg.reactive == "idm":
        rows = [(wi, int(n)) for wi, w in enumerate(windows) if w.followers is not None for n in w.followers]
        cand = [(wi, int(n)) for wi, w in enumerate(windows) if w.followers is None for n in np.flatnonzero(
            w.movable & (w.actors[:, 0, 0] < 0)
            & (np.hypot(w.actors[:, 0, 0], w.actors[:, 0, 1]) <= cfg.follower.max_gap_m + cfg.follower.lateral_m
               + (w.ego_size[0] + w.actor_size[:, 0]) / 2))]
        if cand:
            half = np.array([(windows[wi].ego_size[0] + windows[wi].actor_size[n, 0]) / 2 for wi, n in cand])
            follows = find_followers(np.stack([windows[wi].actors[n, :, :2] for wi, n in cand]), half, cfg.follower)
            rows += [c for c, f in zip(cand, follows, strict=True) if f]
        rows.sort()
        half = np.array([(windows[wi].ego_size[0] + windows[wi].actor_size[n, 0]) / 2 for wi, n in rows])
    reactive_rows = np.round(_react(windows, rows, half, cfg), rnd) if rows else None
    # Contact tests of all windows in one pass: every (window, rollout, actor) pair's first contact
    # with the actors on their log, then the followers again in their reactive motion. Only actors
    # that come near the ego's rollouts (their bounding box grown by both boxes' reach) are tested.
    shapes = {e.shape for e in ego}
    if len(shapes) > 1:
        raise ValueError(f"rollout_outcomes: every window needs the same number of rollouts and steps, got {shapes}")
    w_count = len(windows)
    r_count, k = ego[0].shape[:2] if ego else (0, 0)
    ego_arr = np.stack(ego) if ego else np.zeros((0, 0, 0, 3))
    sizes = np.stack([np.broadcast_to(w.ego_size, (r_count, k, 2)) for w in windows]) if ego else np.zeros((0, 0, 0, 2))
    ego_boxes = grow_boxes(np.concatenate([ego_arr, sizes], axis=-1), cfg.margin_m)  # (W, R, K, 5)
    followers_of: dict[int, list[int]] = {}
    for p, (wi, _) in enumerate(rows):
        followers_of.setdefault(wi, []).append(p)
    relevant: list[np.ndarray] = []
    for wi, w in enumerate(windows):
        reach = np.hypot(*ego_boxes[wi, 0, 0, 3:5]) / 2 + (np.hypot(w.actor_size[:, 0], w.actor_size[:, 1]) / 2)[:, None]
        lo, hi = ego_arr[wi, ..., :2].min(axis=(0, 1)), ego_arr[wi, ..., :2].max(axis=(0, 1))
        with np.errstate(invalid="ignore"):
            near = ((actors[wi][..., 0] >= lo[0] - reach) & (actors[wi][..., 0] <= hi[0] + reach)
                    & (actors[wi][..., 1] >= lo[1] - reach) & (actors[wi][..., 1] <= hi[1] + reach)).any(axis=1)
        relevant.append(np.flatnonzero(near))
    n_max = max((r.size for r in relevant), default=0)
    log_boxes = np.full((w_count, n_max, k, 5), np.nan)
    for wi, w in enumerate(windows):
        idx = relevant[wi]
        log_boxes[wi, :idx.size, :, :3] = actors[wi][idx]
        log_boxes[wi, :idx.size, :, 3:] = w.actor_size[idx, None, :]
    pair_log = contact_steps(ego_boxes, log_boxes)  # (W, R, N_max), K = never
    pair = pair_log.copy()
    if rows:
        own = np.stack([ego_boxes[wi] for wi, _ in rows])  # (P, R, K, 5)
        fol = np.concatenate([reactive_rows, np.broadcast_to(
            np.stack([windows[wi].actor_size[n] for wi, n in rows])[:, None, None, :], reactive_rows.shape[:3] + (2,))],
            axis=-1)  # (P, R, K, 5)
        fol_steps = contact_steps(own.reshape(-1, 1, k, 5), fol.reshape(-1, 1, k, 5)).reshape(len(rows), r_count)
        for p, (wi, n) in enumerate(rows):
            slot = np.flatnonzero(relevant[wi] == n)
            if slot.size:
                pair[wi, :, slot[0]] = fol_steps[p]
            else:  # far from every log-replay position: reactive motion stays behind its log
                relevant[wi] = np.append(relevant[wi], n)
                pair = np.concatenate([pair, np.full((w_count, r_count, 1), k, dtype=np.int64)], axis=2)
                pair_log = np.concatenate([pair_log, np.full((w_count, r_count, 1), k, dtype=np.int64)], axis=2)
                pair[wi, :, relevant[wi].size - 1] = fol_steps[p]
    out = []
    for wi in range(w_count):
        n = relevant[wi].size
        first, first_log = pair[wi, :, :n].min(axis=1, initial=k), pair_log[wi, :, :n].min(axis=1, initial=k)
        which = np.argmin(pair[wi, :, :n], axis=1) if n else np.zeros(r_count, dtype=np.int64)
        touched = first < k
        ps = followers_of.get(wi, [])
        out.append(RolloutOutcomes(
            ego=ego[wi], actors=actors[wi], followers=np.array([rows[p][1] for p in ps], dtype=np.int64),
            reactive=np.stack([reactive_rows[p] for p in ps], axis=1) if ps else np.zeros((r_count, 0, k, 3)),
            contact_step=np.where(touched, first, -1),
            contact_actor=np.where(touched, relevant[wi][which] if n else -1, -1),
            contact_step_log_replay=np.where(first_log < k, first_log, -1)))
    return out


def record_rollouts(labels: dict, ego: FloatArray, ego_speed: FloatArray) -> WindowRollouts:
    """The contact test's inputs for *any* ego trajectories against a record's actors.

    What the labeller judged its leaves against, rebuilt from the record alone: every counted
    actor's state at t and log replay (``labels.actors_future[].state_t`` / ``.rollout``) and the
    followers it found, with their logged speeds (``.speeds``). Feed it to :func:`rollout_outcomes`
    with the record's ``labels.safety`` settings to judge a model's or a baseline's plan exactly as
    a leaf would be judged.

    Args:
        labels: a record's ``labels`` (built by ``labeller=rollout``).
        ego: (R, K+1, 3) ego trajectories from t (x, y, yaw in the ego frame at t; step 0 = 0, 0, 0).
        ego_speed: (R, K+1) their speeds [m/s].

    Raises:
        KeyError: the record lacks the rollout blocks (built by an older ccot or by labeller=cv_ttc).
    """
    counted = [a for a in labels["actors_future"] if a.get("counted", True)]
    k1 = ego.shape[1]
    n = len(counted)
    actors = np.full((n, k1, 3), np.nan)
    speed = np.full((n, k1), np.nan)
    followers = []
    for j, a in enumerate(counted):
        if a.get("state_t") is not None:
            actors[j, 0] = a["state_t"][:3]
            speed[j, 0] = a["state_t"][3]
        actors[j, 1:] = np.array([[np.nan] * 3 if p is None or p[0] is None else p for p in a["rollout"]], dtype=np.float64)
        if a.get("follower"):
            followers.append(j)
            speed[j] = a["speeds"]
    arc = np.concatenate([np.zeros((ego.shape[0], 1)), np.cumsum(np.hypot(*np.moveaxis(np.diff(ego[..., :2], axis=1), -1, 0)),
                                                                 axis=1)], axis=1)
    # The ego path of a free trajectory: its own points (the first trajectory's; callers judge one
    # trajectory per WindowRollouts when their paths differ).
    path = ego[0, :, :2]
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-6])
    path = path[keep]
    if path.shape[0] < 2:
        path = np.vstack([path[:1], path[:1] + [1.0, 0.0]])
    size = np.array([a["size_m"] for a in counted], dtype=np.float64).reshape(n, 2)
    return WindowRollouts(ego=ego, ego_speed=ego_speed, ego_size=np.asarray(labels["ego_size_m"][:2], dtype=np.float64),
                          ego_path=path, ego_arc=arc, actors=actors, actor_speed=speed, actor_size=size,
                          movable=np.zeros(n, dtype=bool), followers=np.asarray(followers, dtype=np.int64))
