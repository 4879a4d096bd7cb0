"""Scoring: records + generation texts -> per-sample rows and a summary. No model needed.

The public entry point is :func:`score_generations`. The metrics config is resolved and validated
once per call (:func:`ccot.scoring.protocol.resolve_metrics`). Every record is scored in isolation: a
record that cannot be scored (a corrupted record) becomes a ``score_error`` row with its message,
counted in the summary, and never stops the run. A record without a generation, or with an
unparseable one, counts as wrong in every metric (its fields are wrong, its trajectory falls back
to ``metrics.unparsed_trajectory`` for L2 and counts as a collision when ``metrics.unparsed_collides``;
every safety score is 0) and is also counted in the parse-failure rates.

The numeric work (L2, box collisions, the safety scores) runs once over all samples as arrays
(samples x waypoints x actors); only reading the texts is per sample. Per-sample values are kept
at full precision and the summary averages those (:mod:`ccot.scoring.aggregate`).
Metric definitions: docs/evaluation.md and ``configs/eval/metrics/*.yaml``.
"""

from __future__ import annotations

import dataclasses
import gc
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from ccot.constants import NUM_WAYPOINTS
from ccot.idm import IDMParams
from ccot.labels.rollout import FollowerRule
from ccot.scoring import consistency as C
from ccot.scoring import metrics as M
from ccot.scoring.aggregate import conventions, summarize, summarize_columns
from ccot.scoring.feasibility import (
    BOUNDS,
    EnvelopeConfig,
    envelope_verdicts,
    labeller_lateral_reference,
    plan_kinematics,
)
from ccot.scoring.parse import (
    LEAF_NAMES,
    STAGE1,
    STAGE2,
    STAGE3,
    STAGE5_META,
    TRAJECTORY,
    VARIANT_FIELDS,
    ParsedOutput,
    norm_text,
    parse_generation,
)
from ccot.scoring.prepare import PreparedRecord, prepare_records
from ccot.scoring.protocol import MetricsConfig, metric_config_hash, protocol_card, resolve_metrics
from ccot.scoring.reward import REWARD_KEYS, RewardWeights, load_reward_weights, reward_terms
from ccot.scoring.safety import SCORE_KEYS, safety_scores

SUBSETS = ("positive", "negative", "mixed")
STAGES: dict[str, tuple[str, ...]] = {
    "stage1_scene": STAGE1,
    "stage2_critical_object": STAGE2,
    "stage3_risk": STAGE3,
    "stage4_counterfactual": LEAF_NAMES,
    "stage5_meta_action": STAGE5_META,
}
LANGUAGE_FIELDS = STAGE1 + STAGE2 + STAGE3 + LEAF_NAMES + STAGE5_META


def metrics_config(cfg: Any = None) -> dict[str, Any]:
    """The resolved metrics config as a plain dict (``configs/eval/metrics/<preset>.yaml`` + ``cfg``).

    Raises:
        ccot.config.ConfigError: an unknown key or a wrong value (a ``ValueError``).
    """
    return resolve_metrics(cfg).model_dump(mode="json")


_SYNONYMS: dict[str, dict[str, dict[str, str]]] = {}


def _synonym_tables(cfg: MetricsConfig) -> dict[str, dict[str, str]]:
    """The free-text synonyms, normalised like the fields (cached per config)."""
    key = metric_config_hash(cfg)
    if key not in _SYNONYMS:
        _SYNONYMS[key] = {f: {norm_text(k): norm_text(v) for k, v in t.items()} for f, t in cfg.synonyms.items()}
    return _SYNONYMS[key]


# ----------------------------------------------------------------------------------------------
# Per-sample text work


@cache
def _variant_plan(variant: str) -> dict[str, Any]:
    """What a variant's rows hold, worked out once: scored names, their keys, stages, leaves."""
    expected = VARIANT_FIELDS[variant]
    names = tuple(n for n in expected if n != TRAJECTORY)
    return {
        "expected": expected,
        "names": names,
        "keys": tuple(n.split(".", 1)[1] for n in names),
        "lang": tuple(n for n in expected if n in LANGUAGE_FIELDS),
        "stages": tuple((s, tuple(n for n in ns if n in names), sum(n in names for n in ns)) for s, ns in STAGES.items()),
        "leaves": tuple((n, n.split(".", 1)[1]) for n in LEAF_NAMES) if LEAF_NAMES[0] in expected else (),
        "risk": "risk.level" in expected,
        "meta": "meta.short" in expected,
        "critical": "critical.category" in expected,
        "scene": "scene.weather" in expected,
    }


# Where the schema expects a description (free text): the scene, and each named critical object's
# category and behaviour. A placeholder is no description.
_SCENE_DESCRIPTIONS = STAGE1
_CRITICAL_DESCRIPTIONS = ("critical.category", "critical.behavior")
_PLACEHOLDERS = frozenset({"none", "unknown", "n/a", "na", "null", "nil", "nothing", "empty", "?", "...", "tbd", "xxx"})


def _described(value: Any) -> bool:
    """A non-empty description that is not a placeholder (the parser has normalised it already)."""
    return isinstance(value, str) and bool(value) and value not in _PLACEHOLDERS


def _text_row(prep: PreparedRecord, text: str | None, cfg: MetricsConfig,
              synonyms) -> tuple[dict[str, Any], ParsedOutput, list[bool]]:
    """The row's fields that come from the text (parse, field verdicts, risk, meta-action, tree), and
    the verdict of each scored field in the variant's order (for the summary's columns)."""
    variant = cfg.variant
    plan = _variant_plan(variant)
    pred = parse_generation(text, variant, cfg.max_abs_coordinate_m) if text is not None else ParsedOutput(
        error="no generation for this record", failures={n: "no generation" for n in plan["expected"]})
    truth = prep.truth
    pf, tf, failures = pred.fields, truth.fields, pred.failures
    t_present, p_present = tf.get("critical.present", False), pf.get("critical.present", False)
    d_abs, d_rel = cfg.distance.abs_tol_m, cfg.distance.rel_tol
    row: dict[str, Any] = dict(prep.meta)
    row["variant"] = variant
    row["parse"] = pred.to_dict() | {"generated": text is not None}
    row["generation"] = text
    fields: dict[str, dict[str, Any]] = {}
    correct: dict[str, bool] = {}
    for name, key in zip(plan["names"], plan["keys"], strict=True):
        p, t = pf.get(name), tf.get(name)
        if name in failures or name not in pf:
            ok = False
        elif name.startswith("critical.") and (not t_present or not p_present):
            ok = t_present == p_present  # "no critical object" right only when there is none
        elif name == "critical.distance_m":
            ok = M.distance_correct(p, t, d_abs, d_rel)
        else:
            table = synonyms.get(key)
            pv = table.get(p, p) if table and isinstance(p, str) else p
            tv = table.get(t, t) if table and isinstance(t, str) else t
            ok = tv is not None and pv == tv
        correct[name] = ok
        fields[name] = {"pred": p, "truth": t, "correct": ok}
    row["fields"] = fields
    row["lang_correct"] = sum(correct[n] for n in plan["lang"])
    row["lang_total"] = len(plan["lang"])
    row["stage_correct"] = {s: [sum(correct[n] for n in ns), total] for s, ns, total in plan["stages"]}
    if plan["critical"]:  # the critical object matched by id; "none" right only where the labels have none
        same = t_present == p_present and (not t_present or (truth.critical_id is not None
                                                             and pred.critical_id == truth.critical_id))
        row["critical_id"] = {"pred": pred.critical_id if p_present else None,
                              "truth": truth.critical_id if t_present else None, "correct": same}
    if plan["scene"]:
        expected_desc = _SCENE_DESCRIPTIONS + (_CRITICAL_DESCRIPTIONS if p_present else ())
        row["descriptions_filled"] = [sum(_described(pf.get(n)) for n in expected_desc), len(expected_desc)]
    row["risk_truth"] = tf.get("risk.level")
    if plan["risk"]:
        row["risk_pred"] = pf.get("risk.level")
        row["risk_correct"] = correct["risk.level"]
    row["meta_truth"] = [tf.get("meta.short"), tf.get("meta.long")]
    if plan["meta"]:
        p_meta = (pf.get("meta.short"), pf.get("meta.long"))
        row["meta_pred"] = list(p_meta)
        row["meta_correct"] = correct["meta.short"] and correct["meta.long"]
        if plan["leaves"]:
            safe_leaves = [key for name, key in plan["leaves"] if pf.get(name) == "Safe"]
            row["model_safe_leaves"] = safe_leaves
            row["tree_consistent"] = None not in p_meta and f"{p_meta[0]}-{p_meta[1]}" in safe_leaves
    if plan["leaves"]:
        row["cf_correct"] = {key: correct[name] for name, key in plan["leaves"]}
    traj = pf.get(TRAJECTORY)
    row["trajectory_parsed"] = traj is not None
    row["trajectory_implausible"] = pred.trajectory_implausible
    row["trajectory_pred"] = [list(q) for q in traj] if traj is not None else None
    row["trajectory_truth"] = prep.truth_list
    return row, pred, [correct[n] for n in plan["names"]]


# ----------------------------------------------------------------------------------------------
# Batched numbers


def _fmt_h(h: float) -> str:
    return f"{h:g}s"


def _numeric(rows: list[dict[str, Any]], preps: list[PreparedRecord], preds: list[np.ndarray | None],
             cfg: MetricsConfig, idm: IDMParams, rule: FollowerRule) -> dict[str, np.ndarray]:
    """L2, waypoint collisions and safety scores of every row, in one pass over all samples.

    Returns the same numbers as (S,) arrays (NaN = absent), for the summary.
    """
    s_count = len(rows)
    arrays: dict[str, np.ndarray] = {}
    if not s_count:
        return arrays
    parsed = np.array([p is not None for p in preds], dtype=bool)
    wp = np.zeros((s_count, NUM_WAYPOINTS, 2))  # "stationary" fallback of an unreadable trajectory
    for i, p in enumerate(preds):
        if p is not None:
            wp[i] = p
    nan6 = np.full((NUM_WAYPOINTS, 2), np.nan)
    truth = np.stack([p.truth_traj if p.truth_traj is not None else nan6 for p in preps])
    expert = np.stack([p.expert_traj if p.expert_traj is not None else nan6 for p in preps])
    times = np.stack([p.times for p in preps])
    same_times = bool(np.all(np.abs(times - times[:1]) < 1e-9))
    refs = {"l2": truth if cfg.l2_reference == "target" else expert, "l2_target": truth, "l2_expert": expert}
    for prefix, ref in refs.items():
        err = M.l2_errors_batch(wp, ref)  # NaN rows: no reference
        has = np.isfinite(err).all(axis=1)
        vals = {}
        for conv in cfg.l2_conventions:
            for h in cfg.horizons_s:
                if same_times:
                    vals[f"{prefix}_{conv}@{_fmt_h(h)}"] = M.l2_horizon_batch(err, h, conv, times[0])
                else:
                    vals[f"{prefix}_{conv}@{_fmt_h(h)}"] = np.array(
                        [M.l2_at_horizon(e, h, conv, t) for e, t in zip(err, times, strict=True)])
        err_l = err.tolist()
        val_l = {k: v.tolist() for k, v in vals.items()}
        arrays.update({k: np.where(has, v, np.nan) for k, v in vals.items()})
        per_waypoint, keys = f"{prefix}_per_waypoint", list(val_l)
        for row, has_ref, e, *v in zip(rows, has.tolist(), err_l, *val_l.values(), strict=True):
            if has_ref:
                row[per_waypoint] = e
                row.update(zip(keys, v, strict=True))
    # Waypoint collisions, every sample x step x actor at once.
    c = cfg.collision
    n_max = max((p.actor_boxes.shape[0] for p in preps), default=0)
    actors = np.full((s_count, n_max, NUM_WAYPOINTS, 5), np.nan)
    for i, p in enumerate(preps):
        actors[i, : p.actor_boxes.shape[0]] = p.actor_boxes
    lw = np.stack([p.ego_lw for p in preps])
    ego = M.ego_boxes_batch(wp, lw, c.heading, c.min_heading_step_m, c.box_offset_m)
    hit = M.collision_hits_batch(ego, actors)  # (S, N, K)
    steps = hit.any(axis=1)
    steps[~parsed] = bool(cfg.unparsed_collides)
    masked = np.zeros_like(steps)
    target_steps = None
    if np.isfinite(truth).all(axis=(1, 2)).any():
        target_ego = M.ego_boxes_batch(np.nan_to_num(truth), lw, c.heading, c.min_heading_step_m, c.box_offset_m)
        target_steps = M.collision_hits_batch(target_ego, actors).any(axis=1)
    if c.gt_mask == "expert":
        expert_ego = M.ego_boxes_batch(np.nan_to_num(expert), lw, c.heading, c.min_heading_step_m, c.box_offset_m)
        masked = M.collision_hits_batch(expert_ego, actors).any(axis=1) & np.isfinite(expert).all(axis=(1, 2))[:, None]
    counted = steps & ~masked
    aggs = {}
    for h in cfg.horizons_s:
        for agg, v in M.collision_aggregates_batch(counted, h, times[0]).items():
            aggs[f"coll_{agg}@{_fmt_h(h)}"] = v.tolist()
            arrays[f"coll_{agg}@{_fmt_h(h)}"] = v
    t3 = M.time_mask(times[0], 3.0)
    steps_l, masked_l = steps.tolist(), masked.tolist()
    target_any = target_steps[:, t3].any(axis=1).tolist() if target_steps is not None else None
    has_truth = np.array([p.truth_traj is not None for p in preps])
    if target_steps is not None:
        arrays["target_coll_any@3s"] = np.where(has_truth, target_steps[:, t3].any(axis=1), np.nan)
    arrays["n_actor_poses_extrapolated"] = np.array([p.n_extrapolated for p in preps], dtype=np.float64)
    arrays["full_future"] = np.array([p.full_future for p in preps], dtype=np.float64)
    hit_ids: dict[int, list[list[Any]]] = {}
    for i, n, k in zip(*(a.tolist() for a in np.nonzero(hit & parsed[:, None, None])), strict=True):
        hit_ids.setdefault(i, [[] for _ in range(NUM_WAYPOINTS)])[k].append(preps[i].actor_ids[n])
    agg_keys = list(aggs)
    for i, (row, p, *agg) in enumerate(zip(rows, preps, *aggs.values(), strict=True)):
        row["n_actors_counted"] = p.actor_boxes.shape[0]
        row["n_actor_poses_extrapolated"] = p.n_extrapolated
        row["full_future"] = p.full_future
        row["coll_steps"] = steps_l[i]
        if c.gt_mask != "none":
            row["coll_steps_gt_masked"] = masked_l[i]
        row["coll_actor_ids"] = hit_ids.get(i) or [[] for _ in range(NUM_WAYPOINTS)]
        row.update(zip(agg_keys, agg, strict=True))
        if target_any is not None and p.truth_traj is not None:
            row["target_coll_any@3s"] = float(target_any[i])
    # Safety scores of the plans whose records carry the rollout blocks.
    ok = [i for i, p in enumerate(preps) if p.safety is not None]
    for i, p in enumerate(preps):
        if p.safety is None and cfg.safety.enabled:
            rows[i]["safety_error"] = p.safety_error
    if ok:
        res = safety_scores([preps[i].safety for i in ok], wp[ok], parsed[ok], cfg.safety, idm, rule)
        for key in (*SCORE_KEYS, "plan_contact_log_replay"):
            full = np.full(s_count, np.nan)
            full[ok] = res[key]
            arrays[key] = full
        keys = list(res)
        for i, *vals in zip(ok, *(v.tolist() for v in res.values()), strict=True):
            row = rows[i]
            row.update(zip(keys, [None if v != v else v for v in vals], strict=True))  # NaN -> None (undefined)
            if row["plan_contact_actor_id"] is not None:
                row["plan_contact_actor_id"] = int(row["plan_contact_actor_id"])
    return arrays


_OUTCOMES = ("Safe", "Unsafe")


def _consistency_and_reward(rows: list[dict[str, Any]], preps: list[PreparedRecord], preds: list[np.ndarray | None],
                            cfg: MetricsConfig, weights: RewardWeights) -> dict[str, np.ndarray]:
    """Each row's ``feasibility``, ``consistency`` and ``reward`` blocks (after :func:`_numeric`); the (S,)
    columns keyed ``consistency/<key>`` and ``reward/<term>`` for the summary's blocks."""
    crecs = [p.consistency for p in preps]
    # Only a stated leaf outcome is checked against the contact test: records whose answers state none
    # (an unreadable answer, a variant without leaves) are not re-checked.
    claimed = [c for c, row in zip(crecs, rows, strict=True) if c is not None and c.leaf_safe is None
               and any(row["parse"]["fields"].get(n) in _OUTCOMES for n in LEAF_NAMES)]
    C.recheck_leaves(list({id(c): c for c in claimed}.values()))
    for row, p in zip(rows, preps, strict=True):
        if p.consistency is None:
            row["consistency_error"] = p.consistency_error
    _feasibility(rows, preps, preds, weights.envelope)
    cols = {f"consistency/{k}": v for k, v in C.sample_consistency(rows, crecs, preds, cfg.variant).items()}
    cols.update({f"reward/{k}": v for k, v in reward_terms(rows, weights).items()})
    return cols


def _lateral_references(preps: Sequence[PreparedRecord], envelope: EnvelopeConfig) -> None:
    """Fill each record's envelope lateral reference once (its leaves' and expert's largest lateral acceleration)."""
    todo = list({id(p): p for p in preps if p.lateral_reference_mps2 is None}.values())
    if not todo:
        return
    nan_tree = np.full((len(LEAF_NAMES), NUM_WAYPOINTS, 2), np.nan)
    nan6 = np.full((NUM_WAYPOINTS, 2), np.nan)
    leaves = np.stack([p.leaf_waypoints if p.leaf_waypoints is not None else nan_tree for p in todo])
    expert = np.stack([p.expert_traj if p.expert_traj is not None else nan6 for p in todo])
    ref = labeller_lateral_reference(leaves, expert, np.array([p.ego_speed_mps for p in todo]), envelope,
                                     todo[0].times).tolist()
    for p, r in zip(todo, ref, strict=True):
        p.lateral_reference_mps2 = r


def _feasibility(rows: list[dict[str, Any]], preps: Sequence[PreparedRecord], preds: Sequence[np.ndarray | None],
                 envelope: EnvelopeConfig) -> None:
    """Each row's ``feasibility`` block: the plan's kinematic extremes, the record's bounds, the bounds it
    breaks (:mod:`ccot.scoring.feasibility`); None for an unreadable trajectory."""
    ok = [i for i, p in enumerate(preds) if p is not None]
    for i in range(len(rows)):
        rows[i]["feasibility"] = None
    if not ok:
        return
    sel = [preps[i] for i in ok]
    _lateral_references(sel, envelope)
    v0 = np.array([p.ego_speed_mps for p in sel])
    kin = plan_kinematics(np.stack([preds[i] for i in ok]), v0, envelope.min_heading_step_m, sel[0].times)
    broken, bounds = envelope_verdicts(kin, v0, np.array([p.v_max_mps for p in sel]),
                                       np.array([p.lateral_reference_mps2 for p in sel]), envelope)
    values = {k: v.tolist() for k, v in vars(kin).items()} | {k: v.tolist() for k, v in bounds.items()}
    broken_l = broken.tolist()
    for j, i in enumerate(ok):
        names = [b for b, hit in zip(BOUNDS, broken_l[j], strict=True) if hit]
        rows[i]["feasibility"] = {"feasible": not names, "broken": names, **{k: v[j] for k, v in values.items()}}


def score_texts(prepared: Sequence[PreparedRecord], texts: Sequence[str | None], cfg: Any = None, *,
                agents: Mapping[str, Any] | None = None, reward: Any = None) -> list[dict[str, Any]]:
    """Per-sample rows of ``texts[i]`` answering ``prepared[i]`` (a record may repeat), without a summary:
    the rows :func:`score_generations` writes, for callers that score many answers per record (GRPO rewards)."""
    mcfg = resolve_metrics(cfg)
    if len(prepared) != len(texts):
        raise ValueError(f"score_texts: {len(prepared)} records but {len(texts)} texts")
    idm_cfg = IDMParams(**dict((agents or {}).get("idm") or {}))
    rule = FollowerRule(**dict((agents or {}).get("follower") or {}))
    synonyms = _synonym_tables(mcfg)
    rows, preds = [], []
    for prep, text in zip(prepared, texts, strict=True):
        row, pred, _ = _text_row(prep, text, mcfg, synonyms)
        rows.append(row)
        traj = pred.fields.get(TRAJECTORY)
        preds.append(None if traj is None else np.asarray(traj, dtype=np.float64))
    _numeric(rows, list(prepared), preds, mcfg, idm_cfg, rule)
    _consistency_and_reward(rows, list(prepared), preds, mcfg, load_reward_weights(reward))
    return rows


def _generations_dict(generations: Mapping[str, str] | Iterable[Mapping[str, Any]]) -> dict[str, str | None]:
    if isinstance(generations, Mapping):
        return dict(generations)
    out: dict[str, str | None] = {}
    for k, g in enumerate(generations):
        gid = g["id"]
        if gid in out:
            raise ValueError(f"generations: duplicate id {gid!r} (row {k + 1}); one answer per record is scored, "
                             "never the last one silently")
        out[gid] = g.get("text")
    return out


def score_generations(records: Sequence[Mapping[str, Any]], generations: Mapping[str, str] | Iterable[Mapping[str, Any]],
                      cfg: Any = None, *, prepared: Sequence[PreparedRecord | str] | None = None,
                      dataset: str | Path | None = None, split: str | None = None, seeds: Sequence[int] | None = None,
                      agents: Mapping[str, Any] | None = None, reward: Any = None
                      ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Score generation texts against records.

    Args:
        records: dataset records (docs/records.md), every one is scored.
        generations: ``{id: text}`` or an iterable of ``{"id", "text"}`` rows (a repeated id is an
            error). Records without a generation count as unparseable.
        cfg: the metrics config (a :class:`MetricsConfig`, a dict or DictConfig of
            ``configs/eval/metrics/<preset>.yaml`` keys, or None for the default preset).
            ``variant`` says which answer format the texts follow.
        prepared: :func:`prepare_records` of ``records`` under the same config (reused across calls).
        dataset, split, seeds: provenance for the protocol card (the dataset's manifest is hashed).
        agents: the contact test's IDM and follower settings (``{"idm": {...}, "follower": {...}}``,
            e.g. the dataset manifest's labeller config); defaults when absent.
        reward: the ``eval/reward`` config of the per-sample reward (:func:`ccot.scoring.reward.load_reward_weights`).

    Returns:
        ``(per_sample, summary)``: one row per record (every field, every metric, or ``score_error``),
        and ``{"variant", "n", "n_missing_generations", "n_score_errors", "score_errors", "subsets",
        "groups", "conventions", "notes", "protocol", "metrics_config"}``.
    """
    was_enabled = gc.isenabled()
    gc.disable()  # scoring allocates millions of small objects and frees them in bulk: no cycle collections
    try:
        return _score(records, generations, cfg, prepared, dataset, split, seeds, agents, reward)
    finally:
        if was_enabled:
            gc.enable()


def _score(records, generations, cfg, prepared, dataset, split, seeds, agents, reward=None):
    mcfg = resolve_metrics(cfg)
    rweights = load_reward_weights(reward)
    gens = _generations_dict(generations)
    preps = list(prepared) if prepared is not None else prepare_records(records, mcfg)
    if len(preps) != len(records):
        raise ValueError(f"prepared holds {len(preps)} records, records {len(records)}")
    idm_cfg = IDMParams(**dict((agents or {}).get("idm") or {}))
    rule = FollowerRule(**dict((agents or {}).get("follower") or {}))
    synonyms = _synonym_tables(mcfg)
    rows: list[dict[str, Any]] = []
    good_rows, good_preps, good_preds, good_verdicts = [], [], [], []
    errors = []
    for rec, prep in zip(records, preps, strict=True):
        rid = rec.get("id") if isinstance(rec, Mapping) else None
        try:
            if isinstance(prep, str):
                raise ValueError(prep)
            row, pred, verdicts = _text_row(prep, gens.get(prep.meta["id"]), mcfg, synonyms)
        except Exception as exc:  # noqa: BLE001 - scored in isolation: the failure is a counted row
            msg = f"{type(exc).__name__}: {exc}"[:500] if not isinstance(prep, str) else prep
            rows.append({"id": rid, "score_error": msg, "subset": None})
            errors.append({"id": rid, "error": msg})
            continue
        rows.append(row)
        good_rows.append(row)
        good_preps.append(prep)
        traj = pred.fields.get(TRAJECTORY)
        good_preds.append(None if traj is None else np.asarray(traj, dtype=np.float64))
        good_verdicts.append(verdicts)
    arrays = _numeric(good_rows, good_preps, good_preds, mcfg, idm_cfg, rule)
    extra_cols = _consistency_and_reward(good_rows, good_preps, good_preds, mcfg, rweights)
    names = _variant_plan(mcfg.variant)["names"]
    if good_verdicts and names:
        verdict_cols = np.array(good_verdicts, dtype=np.float64)  # (S, fields) 0/1
        arrays.update({f"field_acc/{n}": verdict_cols[:, j] for j, n in enumerate(names)})
    ids = {r.get("id") for r in rows}
    extra = [g for g in gens if g not in ids]
    subsets, groups, scene_stats = summarize(good_rows, mcfg, arrays)
    n_ex = subsets["mixed"].get("n_actor_poses_extrapolated", 0)
    notes = [f"Other actors past a recording's end are extrapolated at constant velocity ({n_ex} extrapolated actor "
             "poses among the counted actors)."]
    n_missing = sum(1 for r in good_rows if not r["parse"]["generated"])
    if n_missing:
        notes.append(f"N={len(rows)}, {n_missing} missing: {n_missing} records have no generation and count as "
                     "unparseable answers (an interrupted run? ccot eval resumes it; missing=error refuses).")
    if extra:
        notes.append(f"{len(extra)} generation ids match no record and were ignored (first: "
                     f"{', '.join(map(str, extra[:5]))}).")
    if errors:
        notes.append(f"{len(errors)} records could not be scored (score_error rows in per_sample.jsonl); they are "
                     "left out of every metric.")
    n_implausible = sum(bool(r.get("trajectory_implausible")) for r in good_rows)
    if n_implausible:
        notes.append(f"{n_implausible} trajectories had implausible coordinates (beyond {mcfg.max_abs_coordinate_m:g} m) "
                     "and were rejected as unparseable.")
    n_no_safety = sum(1 for r in good_rows if r.get("safety_error"))
    if n_no_safety:
        notes.append(f"{n_no_safety} records lack the rollout blocks (built before labeller 2.3 by labeller=cv_ttc, or before ccot 0.2; rebuild): no safety scores for them.")
    summary = {
        "variant": mcfg.variant,
        "n": len(rows),
        "n_missing_generations": n_missing,
        "n_implausible_trajectories": n_implausible,
        "n_score_errors": len(errors),
        "score_errors": errors[:100],
        "subsets": subsets,
        "groups": groups,
        "conventions": conventions(mcfg),
        "notes": notes,
        "protocol": protocol_card(mcfg, dataset=dataset, split=split, seeds=list(seeds or []),
                                  safety_agents={"idm": dataclasses.asdict(idm_cfg), "follower": dataclasses.asdict(rule),
                                                 "source": (agents or {}).get("source", "defaults")}),
        "metrics_config": mcfg.model_dump(mode="json"),
        "metric_config_hash": metric_config_hash(mcfg),
    }
    summary.update(_extra_blocks(good_rows, mcfg, extra_cols, rweights, scene_stats))
    summary["_scene_stats"] = scene_stats  # written to scene_stats.json by the caller, not into summary.json
    return rows, summary


def _extra_blocks(rows: list[dict[str, Any]], cfg: MetricsConfig, cols: dict[str, np.ndarray], weights: RewardWeights,
                 scene_stats: dict[str, Any]) -> dict[str, Any]:
    """The summary's ``consistency`` and ``reward`` blocks (subsets and groups, intervals as for every
    metric); their per-scenario sums join ``scene_stats`` under the same prefixed keys."""
    present = {k: v for k, v in cols.items() if np.isfinite(v).any()}
    columns = {k: (np.nan_to_num(v, nan=0.0), np.isfinite(v).astype(np.float64)) for k, v in present.items()}
    subsets, groups, stats = summarize_columns(rows, cfg, columns)
    for name, st in stats.items():
        if scene_stats.get(name) and st:
            for key in ("keys", "num", "den"):
                scene_stats[name][key] = scene_stats[name][key] + st[key] if key == "keys" else [
                    a + b for a, b in zip(scene_stats[name][key], st[key], strict=True)]

    def block(prefix: str, summary: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {"n": summary.get("n", 0)}
        if "n_scenarios" in summary:
            out["n_scenarios"] = summary["n_scenarios"]
        for k, v in summary.items():
            if k.startswith(prefix):
                out[k[len(prefix):]] = v
        if "ci95" in summary:
            out["ci95"] = {k[len(prefix):]: v for k, v in summary["ci95"].items() if k.startswith(prefix)}
        return out

    n_no_tree = sum(1 for r in rows if r.get("consistency_error"))
    consistency = {
        "keys": list(C.variant_keys(cfg.variant)),
        "subsets": {s: block("consistency/", v) for s, v in subsets.items()},
        "groups": {g: block("consistency/", v) for g, v in groups.items()},
        "n_without_tree": n_no_tree,
        "tie_tolerance_m": C.TIE_TOLERANCE_M,
        "class_ceiling_m": C.CLASS_CEILING_M,
        "definitions": C.DEFINITIONS,
    }
    broken = {b: sum(b in ((r.get("feasibility") or {}).get("broken") or ()) for r in rows) for b in BOUNDS}
    reward = {
        "weights": weights.model_dump(mode="json"),
        "keys": list(REWARD_KEYS),
        "copied": list(weights.copied),
        "n_infeasible": sum(1 for r in rows if r.get("feasibility") and not r["feasibility"]["feasible"]),
        "envelope_broken": broken,
        "subsets": {s: block("reward/", v) for s, v in subsets.items()},
        "groups": {g: block("reward/", v) for g, v in groups.items()},
    }
    return {"consistency": consistency, "reward": reward}


def score_sample(record: Mapping[str, Any], text: str | None, cfg: Any = None) -> dict[str, Any]:
    """Score one record's generation (None = no generation); returns its per-sample row."""
    rows, _ = score_generations([record], {record["id"]: text} if text is not None else {}, cfg)
    return rows[0]
