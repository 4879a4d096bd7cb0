"""What a record contributes to scoring, prepared once per record and metrics config: truth, arrays, safety and tree inputs.

:func:`prepare_records` turns dataset records into :class:`PreparedRecord` (or the message of a
record that cannot be scored); :mod:`ccot.scoring.score` scores texts against them, and callers that
score many answers per record (the baselines, GRPO's rewarder) prepare once and reuse the result.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccot.constants import NUM_WAYPOINTS, WAYPOINT_TIMES_S
from ccot.labels.rollout import nested_floats
from ccot.labels.schema import LEAF_ORDER, leaves_in_order
from ccot.labels.tree import V_MAX_MPS
from ccot.scoring import consistency as C
from ccot.scoring import metrics as M
from ccot.scoring.parse import TRAJECTORY, ParsedOutput, parse_object
from ccot.scoring.protocol import MetricsConfig, resolve_metrics
from ccot.scoring.safety import SafetyRecord, prepare_safety


def truth_fields(record: Mapping[str, Any]) -> ParsedOutput:
    """The record's ground truth read by the same field readers as the predictions (same normalisation)."""
    return parse_object(record["target"], "full")


# ----------------------------------------------------------------------------------------------
# What each record contributes, prepared once per record and config


@dataclass
class PreparedRecord:
    """A record's truth and arrays for scoring (everything that does not depend on the generation)."""

    meta: dict[str, Any]  # id, scenario, subset, target_source, time_to_impact_s, ...
    truth: ParsedOutput
    truth_traj: np.ndarray | None  # (6, 2)
    expert_traj: np.ndarray | None  # (6, 2)
    times: np.ndarray  # (6,) waypoint times [s]
    ego_lw: np.ndarray  # (2,) ego box for the waypoint collision metric
    actor_boxes: np.ndarray  # (N, 6, 5) counted actors at the waypoint times
    actor_ids: list[Any]
    n_extrapolated: int  # counted actor poses past a recording's end (constant velocity)
    full_future: bool  # the recorded ego future covers the horizon (VAD's fut_valid_flag)
    safety: SafetyRecord | None
    safety_error: str | None
    truth_list: list[list[float]] | None = None  # the target trajectory as written in per_sample rows
    consistency: C.ConsistencyRecord | None = None  # the tree and contact-test inputs (ccot.scoring.consistency)
    consistency_error: str | None = None
    ego_speed_mps: float = 0.0  # [m/s] labels.ego_speed_mps: the envelope's speed at t
    v_max_mps: float = V_MAX_MPS  # [m/s] labels.v_max_mps: the labeller's speed clamp
    leaf_waypoints: np.ndarray | None = None  # (9, 6, 2) labels.leaves[].waypoints in LEAF_ORDER (None: no tree)
    lateral_reference_mps2: float | None = None  # the envelope's lateral reference, filled once (ccot.scoring.score)


def prepare_record(record: Mapping[str, Any], cfg: MetricsConfig) -> PreparedRecord:
    """Truth, trajectories and actor boxes of one record.

    Raises:
        KeyError, TypeError, ValueError: the record is malformed (the caller turns it into a
            ``score_error`` row).
    """
    labels = record["labels"]
    target = record["target"]
    truth = truth_fields(record)
    tt = truth.fields.get(TRAJECTORY)
    ef = labels.get("expert_future")
    times = np.asarray(labels.get("waypoint_times_s") or WAYPOINT_TIMES_S, dtype=np.float64)
    if times.shape != (NUM_WAYPOINTS,):
        raise ValueError(f"labels.waypoint_times_s must hold {NUM_WAYPOINTS} times, got {labels.get('waypoint_times_s')}")
    c = cfg.collision
    if c.ego_size_m is not None:
        ego_lw = np.asarray(c.ego_size_m, dtype=np.float64)
    else:
        ego_lw = np.asarray((labels.get("ego_size_m") or c.default_ego_size_m)[:2], dtype=np.float64)
        if ego_lw.shape != (2,) or not np.isfinite(ego_lw).all():  # e.g. [1.0]: would break the batch's stack later
            raise ValueError(f"labels.ego_size_m must start with the ego's length and width [m], got {labels.get('ego_size_m')}")
    actors = labels.get("actors_future") or []
    keep = M.counted_mask([a.get("category") for a in actors],  # is_static read only where it counts
                          [bool(a.get("is_static")) for a in actors] if not c.include_static else (), c.classes,
                          c.vehicle_classes, c.include_static)
    counted = [a for a, k in zip(actors, keep, strict=True) if k]
    boxes = np.full((len(counted), NUM_WAYPOINTS, 5), np.nan)
    if counted:
        boxes[..., :3] = nested_floats([a["poses"] for a in counted], (len(counted), NUM_WAYPOINTS, 3))
        boxes[..., 3:] = np.array([a["size_m"][:2] for a in counted], dtype=np.float64)[:, None, :]
    n_ex = int(sum([sum(map(bool, a.get("extrapolated") or ())) for a in counted]))
    tti = labels.get("time_to_impact_s")
    meta = {
        "id": record["id"], "scenario": record.get("scenario"), "scenario_type": record.get("scenario_type"),
        "frame": record.get("frame"), "collision_scene": bool(record.get("collision_scene")),
        "subset": "negative" if record.get("collision_scene") else "positive",
        "target_source": labels.get("target_source"), "time_to_impact_s": tti,
    }
    safety, safety_error = None, None
    if cfg.safety.enabled:
        try:
            safety = prepare_safety(record, cfg.safety)
        except (KeyError, TypeError, ValueError, StopIteration) as exc:
            safety_error = f"{type(exc).__name__}: {exc}"
    del target
    crec, crec_error = None, None
    try:
        crec = C.prepare_consistency(record, safety)
    except (KeyError, TypeError, ValueError) as exc:
        crec_error = f"{type(exc).__name__}: {exc}"
    leaf_wp = crec.leaf_waypoints if crec is not None else _leaf_waypoints(labels)
    return PreparedRecord(
        meta=meta, truth=truth,
        truth_traj=None if tt is None else np.asarray(tt, dtype=np.float64),
        expert_traj=None if ef is None else np.asarray(ef, dtype=np.float64).reshape(NUM_WAYPOINTS, 2),
        times=times, ego_lw=ego_lw, actor_boxes=boxes, actor_ids=[a.get("id") for a in counted], n_extrapolated=n_ex,
        full_future=int(labels.get("future_steps_extrapolated") or 0) == 0, safety=safety, safety_error=safety_error,
        truth_list=None if tt is None else [list(q) for q in tt], consistency=crec, consistency_error=crec_error,
        ego_speed_mps=float(labels.get("ego_speed_mps") or 0.0), v_max_mps=float(labels.get("v_max_mps") or V_MAX_MPS),
        leaf_waypoints=leaf_wp)


def _leaf_waypoints(labels: Mapping[str, Any]) -> np.ndarray | None:
    """(9, 6, 2) the leaves' waypoints in LEAF_ORDER, None where the record has no complete tree."""
    try:
        return nested_floats([lf["waypoints"] for lf in leaves_in_order(labels)], (len(LEAF_ORDER), NUM_WAYPOINTS, 2))
    except (KeyError, TypeError, ValueError):
        return None


def prepare_records(records: Sequence[Mapping[str, Any]], cfg: Any = None) -> list[PreparedRecord | str]:
    """:func:`prepare_record` of each record, or the error message of a record that cannot be scored.

    Reuse the result across several :func:`score_generations` calls on the same records and config
    (``prepared=``), e.g. the baselines.
    """
    mcfg = resolve_metrics(cfg)
    out: list[PreparedRecord | str] = []
    for rec in records:
        try:
            out.append(prepare_record(rec, mcfg))
        except Exception as exc:  # noqa: BLE001 - one broken record must not stop the run; it is counted
            out.append(f"{type(exc).__name__}: {exc}"[:500])
    return out
