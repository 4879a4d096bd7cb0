"""Consistency of an answer's reasoning with its own plan, checked by re-simulation (docs/evaluation.md).

Per-sample figures, computed for all samples at once as arrays:

- ``plan_meta_agreement``: does the trajectory do what its stated meta-action says? The trajectory's
  *distance profile* (the distance travelled along its own polyline at each waypoint time, from the
  ego at t: :func:`ccot.labels.tree.distance_profiles`) is compared with each of the 9 leaves'
  profiles (the same function on ``labels.leaves[].waypoints``, rolled out from the same ego state)
  by the mean absolute difference over the 6 waypoints; the path's shape does not enter (a plan
  drawn straight through a turn at the leaf's speed does that leaf). The trajectory's **class** is
  the nearest leaf and every leaf within :data:`TIE_TOLERANCE_M` of it (leaves whose profiles are
  equal within the tolerance form one class: every braking leaf of a stopped ego, acc and main at
  the speed clamp). **No class** when the nearest profile is farther than :data:`CLASS_CEILING_M`
  (the plan does none of the 9 meta-actions). The sample **agrees** when the class is exactly its
  stated meta-action; when the class holds the stated leaf and another one the sample is
  **undecidable** (``plan_meta_undecidable`` 1, ``plan_meta_agreement`` null: counted apart, never
  as agreement, left out of the agreement share). An unreadable trajectory or meta-action, or a
  trajectory without a class, disagrees. The labeller picks an expert target's meta-action by the
  same two functions (:func:`ccot.labels.tree.select_leaf`), so a target agrees with itself.
- ``leaf_claims_verified``: the share of the 9 stated Safe/Unsafe outcomes that the labeller's
  contact test confirms on the leaf's own rollout: the ego box grown by ``labels.safety.margin_m``
  against every counted actor's box within each 0.1 s step from t (the continuous test
  :func:`ccot.geometry.swept_contacts`, poses at 4 decimals), the actors on their log replay and the followers on the reactive rollout the
  labeller recorded under that leaf (``labels.leaves[].reactive``). The verdicts are recomputed from
  the record once per record (:func:`recheck_leaves`), not read from ``labels.leaves[].safe``; the
  labels' own claims therefore score 1.0 because the test reproduces them. An unreadable leaf is an
  unverified claim (an unparseable answer: 9 of 9).
- ``stated_safe_plan_collides``: the answer states its own meta-action's leaf Safe, while its
  trajectory makes contact under the same contact test as the leaves (``plan_contact``: the tracked
  plan against the record's actors, followers reacting; where the safety scores are disabled, the
  waypoint collision test ``coll_steps``; an unreadable trajectory collides). A sample without a
  readable claim for its meta-action states nothing Safe (0).

``cot_effect`` (an intervention on a model) lives in :mod:`ccot.eval.intervention`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ccot.constants import NUM_WAYPOINTS, ROLLOUT_STEPS
from ccot.geometry import swept_contacts, xy_bounds
from ccot.labels.rollout import ROUND_DECIMALS, PlanActors, nested_floats, record_plan_actors
from ccot.labels.schema import LEAF_ORDER, leaves_in_order
from ccot.labels.tree import distance_profiles, profile_distances
from ccot.scoring.parse import LEAF_NAMES, VARIANT_FIELDS

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# [m] leaves whose profile distance is this close to the nearest one share the class: equal profiles
# (clamped speeds) differ by the records' 4-decimal rounding, an answer's 2-decimal waypoints move a
# profile distance by < 0.01 m.
TIE_TOLERANCE_M = 0.01
# [m] no class beyond this mean profile distance to the nearest leaf: neighbouring leaves' profiles lie
# ~1.0-1.2 m apart (mean over the waypoints; acc-acc and main-main 3.8 m), so every plan inside the
# tree's span is within ~0.6 m of a leaf; the labeller's expert futures lie within 0.68 m on fresh sets.
CLASS_CEILING_M = 1.0
N_LEAVES = len(LEAF_ORDER)
LEAF_KEYS = tuple(f"{s}-{lo}" for s, lo in LEAF_ORDER)
KEYS = ("plan_meta_agreement", "plan_meta_undecidable", "leaf_claims_verified", "stated_safe_plan_collides")
RECHECK_CHUNK = 256  # records re-checked per pass (memory ~ chunk x 9 x near actors x 30 x 5 floats)


def variant_keys(variant: str) -> tuple[str, ...]:
    """The consistency figures a variant's answers have (meta-action: agreement; leaves: claims; both: the third)."""
    expected = VARIANT_FIELDS[variant]
    has_meta, has_leaves = "meta.short" in expected, LEAF_NAMES[0] in expected
    return tuple(k for k, ok in zip(KEYS, (has_meta, has_meta, has_leaves, has_meta and has_leaves), strict=True) if ok)


DEFINITIONS = {
    "plan_meta_agreement": "share of the decidable samples whose trajectory's class is exactly the stated meta-action: the "
                           "class is the leaf whose distance profile (distance along the leaf's / the trajectory's own "
                           "polyline at each waypoint time, from the ego at t) is nearest in mean absolute difference, with "
                           "every leaf within tie_tolerance_m of it; no class beyond class_ceiling_m; an unreadable "
                           "trajectory or meta-action, or one without a class, disagrees",
    "plan_meta_undecidable": "share of samples whose class holds the stated meta-action and another leaf (equal profiles "
                             "or a tie): left out of plan_meta_agreement, never counted as agreement",
    "leaf_claims_verified": "share of the 9 stated leaf outcomes per sample that the labeller's contact test, re-run on each "
                            "leaf's rollout (grown ego box, log replay, followers as labelled under the leaf), confirms; an "
                            "unreadable leaf is unverified",
    "stated_safe_plan_collides": "share of samples stating their own meta-action's leaf Safe while their tracked plan makes "
                                 "contact under the leaves' contact test (plan_contact, followers reacting; an unreadable "
                                 "trajectory collides)",
}


@dataclass
class ConsistencyRecord:
    """What a record contributes to the consistency figures (everything independent of the answer)."""

    leaf_waypoints: FloatArray  # (9, 6, 2) labels.leaves[].waypoints in LEAF_ORDER, ego frame at t
    leaf_safe_label: BoolArray  # (9,) labels.leaves[].safe
    leaf_rollouts: FloatArray  # (9, K, 3) labels.leaves[].rollout (steps t+0.1 ... t+3 s)
    reactive_at: npt.NDArray[np.int64]  # (M, 2) (leaf, actor index) of each recorded follower reaction
    reactive_poses: FloatArray  # (M, K, 3) labels.leaves[].reactive[].rollout: the follower under that leaf
    actors: PlanActors  # the record's counted actors, ego box and margin (ccot.labels.rollout.record_plan_actors)
    leaf_safe: BoolArray | None = None  # (9,) the contact test's verdict on each leaf (recheck_leaves)
    leaf_profiles: FloatArray | None = None  # (9, 6) the leaves' distance profiles (fill_leaf_profiles)


def prepare_consistency(record: Mapping[str, Any], actors: PlanActors | None = None) -> ConsistencyRecord:
    """The tree and the contact-test inputs of a record (every labeller writes them since labeller 2.3).

    Args:
        actors: the record's :func:`record_plan_actors` when the caller already has it (the safety
            scores' :class:`ccot.scoring.safety.SafetyRecord` is one).

    Raises:
        KeyError, TypeError, ValueError: the record lacks the rollout blocks or a leaf (the caller
            records the message and leaves the record out of the consistency figures).
    """
    labels = record["labels"]
    leaves = leaves_in_order(labels)  # KeyError names a missing leaf
    wp = nested_floats([lf["waypoints"] for lf in leaves], (N_LEAVES, NUM_WAYPOINTS, 2))
    roll = nested_floats([lf["rollout"] for lf in leaves], (N_LEAVES, ROLLOUT_STEPS, 3))
    plan_actors = actors if actors is not None else record_plan_actors(labels)
    ids = getattr(plan_actors, "ids", None)  # a SafetyRecord read the same ids from the same actors already
    col = ({i: n for n, i in enumerate(ids.tolist())} if ids is not None else
           {int(a["id"]): n for n, a in enumerate(a for a in labels["actors_future"] if a.get("counted", True))})
    moved = [(j, col[int(f["id"])], f["rollout"]) for j, lf in enumerate(leaves) for f in (lf.get("reactive") or [])
             if int(f["id"]) in col]
    at = np.array([m[:2] for m in moved], dtype=np.int64).reshape(-1, 2)
    poses = nested_floats([m[2] for m in moved], (len(moved), ROLLOUT_STEPS, 3)) if moved else np.zeros((0, ROLLOUT_STEPS, 3))
    return ConsistencyRecord(wp, np.array([bool(lf["safe"]) for lf in leaves]), roll, at, poses, plan_actors)


def fill_leaf_profiles(records: Sequence[ConsistencyRecord]) -> None:
    """Fill each record's ``leaf_profiles`` (:func:`ccot.labels.tree.distance_profiles` of its leaves), all at once."""
    todo = list({id(c): c for c in records if c.leaf_profiles is None}.values())
    if todo:
        for c, prof in zip(todo, distance_profiles(np.stack([c.leaf_waypoints for c in todo])), strict=True):
            c.leaf_profiles = prof


def recheck_leaves(records: Sequence[ConsistencyRecord]) -> None:
    """Fill each record's ``leaf_safe``: the labeller's contact test re-run on its 9 leaf rollouts.

    The grown ego box of every leaf is tested against every counted actor within the 30 steps
    (from the ego at the origin and each actor at its state at t, :func:`ccot.geometry.swept_contacts`), the
    followers on the pose the labeller recorded for them under that leaf, the others on their log
    replay, in passes of :data:`RECHECK_CHUNK` records over the (leaf, actor) pairs whose paths'
    bounding boxes come within both boxes' reach.
    """
    for start in range(0, len(records), RECHECK_CHUNK):
        _recheck_chunk(records[start:start + RECHECK_CHUNK])


def _recheck_chunk(chunk: Sequence[ConsistencyRecord]) -> None:
    k = ROLLOUT_STEPS
    for c in chunk:
        c.leaf_safe = np.ones(N_LEAVES, dtype=bool)
    counts = np.array([c.actors.sizes.shape[0] for c in chunk], dtype=np.int64)
    if not counts.sum():
        return
    ego = np.concatenate([c.leaf_rollouts for c in chunk])  # (R*9, K, 3)
    ego = np.concatenate([np.zeros((ego.shape[0], 1, 3)), ego], axis=1)  # (R*9, K+1, 3) from the ego at t (the origin)
    grown = np.stack([c.actors.ego_size + 2.0 * c.actors.margin_m for c in chunk])  # (R, 2)
    logs = np.round(np.concatenate([c.actors.actors for c in chunk]), ROUND_DECIMALS)  # (A, K+1, 3) state at t, log replay
    sizes = np.concatenate([c.actors.sizes for c in chunk])  # (A, 2)
    rec_of_actor = np.repeat(np.arange(len(chunk)), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # each record's first actor
    # Pre-test (exact): an actor can touch a leaf only if the bounding box of its state at t and log
    # replay comes within both boxes' reach (half diagonals) of the bounding box of the record's 9
    # leaves from the origin (a sweep between poses stays inside their bounding box); the continuous
    # test then runs on its pairs with the 9 leaves (its own swept-circle pre-test per step first).
    e_all = ego.reshape(len(chunk), -1, 3)
    u_lo, u_hi = xy_bounds(e_all)  # (R, 2)
    a_lo, a_hi = xy_bounds(logs, skip_nan=True)  # (A, 2), NaN: never seen
    reach = (np.hypot(grown[:, 0], grown[:, 1])[rec_of_actor] + np.hypot(sizes[:, 0], sizes[:, 1])) / 2  # (A,)
    is_follower = np.concatenate([c.actors.follower for c in chunk]) & np.repeat([c.actors.reactive for c in chunk], counts)
    with np.errstate(invalid="ignore"):  # NaN compares False: an actor never seen is not near
        near_actor = ((a_hi >= u_lo[rec_of_actor] - reach[:, None])
                      & (a_lo <= u_hi[rec_of_actor] + reach[:, None])).all(axis=1)
    near_actor |= is_follower  # a follower moves as the labeller recorded it under each leaf: always tested
    reacted = [(r, c) for r, c in enumerate(chunk) if c.reactive_at.shape[0]]
    if reacted:
        glob = np.concatenate([first[r] + c.reactive_at[:, 1] for r, c in reacted])  # the reacting actors
        near_actor[glob] = True
    cand = np.flatnonzero(near_actor)
    if not cand.size:
        return
    actor = np.repeat(cand, N_LEAVES)  # pairs: each near actor with its record's 9 leaves
    plan = rec_of_actor[actor] * N_LEAVES + np.tile(np.arange(N_LEAVES), cand.size)
    poses = logs[actor]
    if reacted:  # each recorded reaction replaces its follower's log replay in the (leaf, follower) pair
        leaf = np.concatenate([c.reactive_at[:, 0] for _, c in reacted])
        poses[np.searchsorted(cand, glob) * N_LEAVES + leaf, 1:] = np.concatenate([c.reactive_poses for _, c in reacted])
    # The same exact pre-test per (leaf, actor) pair: the leaf's own path and the poses the actor takes under it.
    e_lo, e_hi = xy_bounds(ego, skip_nan=True)  # (R*9, 2)
    p_lo, p_hi = xy_bounds(poses, skip_nan=True)  # (P, 2), NaN: never seen
    r = reach[actor][:, None]
    with np.errstate(invalid="ignore"):
        keep = ((p_hi >= e_lo[plan] - r) & (p_lo <= e_hi[plan] + r)).all(axis=1)
    actor, plan, poses = actor[keep], plan[keep], poses[keep]
    ego_boxes = np.concatenate([ego[plan], np.broadcast_to(grown[rec_of_actor[actor]][:, None], (plan.size, k + 1, 2))], axis=-1)
    actor_boxes = np.concatenate([poses, np.broadcast_to(sizes[actor][:, None], (plan.size, k + 1, 2))], axis=-1)
    touched = swept_contacts(ego_boxes, actor_boxes)[0].any(axis=1)  # (P,)
    unsafe = np.zeros(len(chunk) * N_LEAVES, dtype=bool)
    unsafe[plan[touched]] = True
    for r, c in enumerate(chunk):
        c.leaf_safe = ~unsafe[r * N_LEAVES:(r + 1) * N_LEAVES]


def trajectory_classes(waypoints: FloatArray, leaf_profiles: FloatArray) -> tuple[FloatArray, BoolArray, BoolArray]:
    """Profile distances [m] of S trajectories (S, 6, 2) to their records' 9 leaves (leaf profiles (S, 9, 6)),
    which leaves form each trajectory's class (within :data:`TIE_TOLERANCE_M` of the nearest), and
    whether it has a class at all (nearest within :data:`CLASS_CEILING_M`): (S, 9), (S, 9), (S,)."""
    d = profile_distances(distance_profiles(waypoints), leaf_profiles)  # (S, 9)
    nearest = d.min(axis=1)
    return d, d <= nearest[:, None] + TIE_TOLERANCE_M, nearest <= CLASS_CEILING_M


def sample_consistency(rows: Sequence[dict[str, Any]], crecs: Sequence[ConsistencyRecord | None],
                       preds: Sequence[FloatArray | None], variant: str) -> dict[str, FloatArray]:
    """The consistency figures of scored rows (written into each row's ``consistency`` block).

    Args:
        rows: the scorer's rows (their ``parse.fields``, ``meta_pred``, ``plan_contact`` / ``coll_steps`` are read).
        crecs: each row's :class:`ConsistencyRecord` (leaf_safe filled where the row states a leaf outcome),
            None where the record has no tree.
        preds: each row's parsed trajectory (6, 2), None where unreadable.

    Returns:
        ``{key: (S,) array}``, NaN where the record has no tree (its row gets ``consistency_error``) and,
        for ``plan_meta_agreement``, where the sample is undecidable.
    """
    s_count = len(rows)
    keys = variant_keys(variant)
    out = {key: np.full(s_count, np.nan) for key in keys}
    ok = [i for i, c in enumerate(crecs) if c is not None]
    if not ok or not keys:
        return out
    fill_leaf_profiles([crecs[i] for i in ok])
    leaf_prof = np.stack([crecs[i].leaf_profiles for i in ok])  # (M, 9, 6)
    parsed = np.array([preds[i] is not None for i in ok])
    wp = np.stack([preds[i] if preds[i] is not None else np.zeros((NUM_WAYPOINTS, 2)) for i in ok])
    dist, in_class, has_class = trajectory_classes(wp, leaf_prof)
    has_class &= parsed
    index = {key: j for j, key in enumerate(LEAF_KEYS)}
    fields = [rows[i]["parse"]["fields"] for i in ok]
    meta = [rows[i].get("meta_pred") or [None, None] for i in ok]
    stated = np.array([index.get(f"{m[0]}-{m[1]}", -1) if None not in m else -1 for m in meta])
    m_rows = np.arange(len(ok))
    in_stated = (stated >= 0) & has_class & in_class[m_rows, np.maximum(stated, 0)]
    shared = in_class.sum(axis=1) > 1
    agree = in_stated & ~shared
    undecidable = in_stated & shared
    nearest = np.argmax(in_class, axis=1)  # the first of the class in the tree order
    cls = np.where(in_stated, stated, nearest)
    claims = np.array([[f.get(name) for name in LEAF_NAMES] for f in fields], dtype=object)  # (M, 9) Safe/Unsafe/None
    unchecked = np.ones(N_LEAVES, dtype=bool)  # a record no answer states a leaf of is not re-checked: no claim to verify
    truth = np.stack([crecs[i].leaf_safe if crecs[i].leaf_safe is not None else unchecked for i in ok])  # (M, 9)
    said_safe, said_unsafe = claims == "Safe", claims == "Unsafe"
    verified = ((said_safe & truth) | (said_unsafe & ~truth)).sum(axis=1) / N_LEAVES
    stated_safe = (stated >= 0) & said_safe[m_rows, np.maximum(stated, 0)]
    contact = np.array([bool(rows[i]["plan_contact"]) if rows[i].get("plan_contact") is not None
                        else any(rows[i]["coll_steps"]) for i in ok])
    values = {"plan_meta_agreement": np.where(undecidable, np.nan, agree.astype(np.float64)),
              "plan_meta_undecidable": undecidable.astype(np.float64), "leaf_claims_verified": verified,
              "stated_safe_plan_collides": (stated_safe & contact).astype(np.float64)}
    for key in keys:
        out[key][ok] = values[key]
    dist_l, cls_l, has_l = dist.tolist(), cls.tolist(), has_class.tolist()
    members = [[LEAF_KEYS[j] for j in np.flatnonzero(row)] for row in in_class.tolist()]
    vals_l = {key: values[key].tolist() for key in keys}
    for j, i in enumerate(ok):
        block: dict[str, Any] = {key: (None if vals_l[key][j] != vals_l[key][j] else vals_l[key][j]) for key in keys}
        block["trajectory_class"] = LEAF_KEYS[cls_l[j]] if has_l[j] else None
        block["trajectory_class_leaves"] = members[j] if has_l[j] else []
        if parsed[j]:
            block["trajectory_class_distance_m"] = dist_l[j][cls_l[j]]
        rows[i]["consistency"] = block
    return out
