"""Scoring: records + generation texts -> per-sample rows and a summary. No model needed.

The public entry point is :func:`score_generations`. Every record is scored; a record without a
generation, or with an unparseable one, counts as wrong in every metric (its fields are wrong,
its trajectory falls back to ``metrics.unparsed_trajectory`` for L2 and counts as a collision
when ``metrics.unparsed_collides``) and is also counted in the parse-failure rates.
Metric definitions: docs/evaluation.md and ``configs/eval/metrics/default.yaml``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from typing import Any

import numpy as np

from ccot.eval import metrics as M
from ccot.eval.parse import (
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
from ccot.labels.schema import check_variant, target_to_json

SUBSETS = ("positive", "negative", "mixed")
STAGES: dict[str, tuple[str, ...]] = {
    "stage1_scene": STAGE1,
    "stage2_critical_object": STAGE2,
    "stage3_risk": STAGE3,
    "stage4_counterfactual": LEAF_NAMES,
    "stage5_meta_action": STAGE5_META,
}
LANGUAGE_FIELDS = STAGE1 + STAGE2 + STAGE3 + LEAF_NAMES + STAGE5_META

METRICS_CONFIG = "eval/metrics/default.yaml"


@cache
def _default_metrics() -> dict[str, Any]:
    """``configs/eval/metrics/default.yaml``: the one place the metric defaults live."""
    from omegaconf import OmegaConf

    from ccot.config import config_dir

    return OmegaConf.to_container(OmegaConf.load(config_dir() / METRICS_CONFIG), resolve=True)  # type: ignore[return-value]


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def metrics_config(cfg: Any = None) -> dict[str, Any]:
    """The resolved metrics config: ``configs/eval/metrics/default.yaml`` overridden by ``cfg`` (a dict or DictConfig)."""
    if cfg is None:
        return copy.deepcopy(_default_metrics())
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    out = _merge(_default_metrics(), dict(cfg))
    check_variant(out["variant"])
    for c in out["l2_conventions"]:
        if c not in ("avg", "at"):
            raise ValueError(f"metrics.l2_conventions: unknown convention {c!r}; use 'avg' and/or 'at'")
    if out["l2_reference"] not in ("target", "expert"):
        raise ValueError(f"metrics.l2_reference must be 'target' or 'expert', got {out['l2_reference']!r}")
    if out["unparsed_trajectory"] not in ("stationary",):
        raise ValueError(f"metrics.unparsed_trajectory must be 'stationary', got {out['unparsed_trajectory']!r}")
    return out


def _fmt_h(h: float) -> str:
    return f"{h:g}s"


def _synonym(cfg: dict[str, Any], key: str, value: Any) -> Any:
    if not isinstance(value, str):
        return value
    table = cfg["synonyms"].get(key) or {}
    table = {norm_text(k): norm_text(v) for k, v in table.items()}
    return table.get(value, value)


def truth_fields(record: Mapping[str, Any]) -> ParsedOutput:
    """The record's ground truth read by the same parser as the predictions (same normalisation)."""
    return parse_generation(target_to_json(record["target"], "full"), "full")


def _field_correct(name: str, pred: ParsedOutput, truth: ParsedOutput, cfg: dict[str, Any]) -> bool:
    if name in pred.failures or name not in pred.fields:
        return False
    if name.startswith("critical."):
        t_present, p_present = truth.fields.get("critical.present", False), pred.fields.get("critical.present", False)
        if not t_present or not p_present:
            return t_present == p_present  # "no critical object" right only when there is none
        if name == "critical.distance_m":
            return M.distance_correct(pred.fields[name], truth.fields.get(name), cfg["distance"]["abs_tol_m"], cfg["distance"]["rel_tol"])
    key = name.split(".", 1)[1]
    p, t = _synonym(cfg, key, pred.fields[name]), _synonym(cfg, key, truth.fields.get(name))
    return t is not None and p == t


def _round(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), nd)


def score_sample(record: Mapping[str, Any], text: str | None, cfg: Any = None) -> dict[str, Any]:
    """Score one record's generation (None = no generation); returns the per-sample row."""
    cfg = metrics_config(cfg)
    variant = cfg["variant"]
    expected = VARIANT_FIELDS[variant]
    pred = parse_generation(text, variant) if text is not None else ParsedOutput(
        error="no generation for this record", failures={n: "no generation" for n in expected})
    truth = truth_fields(record)
    labels = record.get("labels", {})
    row: dict[str, Any] = {
        "id": record["id"],
        "scenario": record.get("scenario"),
        "scenario_type": record.get("scenario_type"),
        "frame": record.get("frame"),
        "collision_scene": bool(record.get("collision_scene")),
        "subset": "negative" if record.get("collision_scene") else "positive",
        "target_source": labels.get("target_source"),
        "variant": variant,
        "parse": pred.to_dict() | {"generated": text is not None},
        "generation": text,
    }

    # Language fields (stages 1-5 categorical fields).
    fields: dict[str, dict[str, Any]] = {}
    for name in expected:
        if name == TRAJECTORY:
            continue
        fields[name] = {
            "pred": pred.fields.get(name),
            "truth": truth.fields.get(name),
            "correct": _field_correct(name, pred, truth, cfg),
        }
    row["fields"] = fields
    lang = [n for n in expected if n in LANGUAGE_FIELDS]
    row["lang_correct"] = sum(fields[n]["correct"] for n in lang)
    row["lang_total"] = len(lang)
    row["stage_correct"] = {s: [sum(fields[n]["correct"] for n in names if n in fields), sum(n in fields for n in names)]
                            for s, names in STAGES.items()}

    # Risk.
    row["risk_truth"] = truth.fields.get("risk.level")
    if "risk.level" in expected:
        row["risk_pred"] = pred.fields.get("risk.level")
        row["risk_correct"] = fields["risk.level"]["correct"]
    # Meta-action and tree consistency.
    t_meta = (truth.fields.get("meta.short"), truth.fields.get("meta.long"))
    row["meta_truth"] = list(t_meta)
    if "meta.short" in expected:
        p_meta = (pred.fields.get("meta.short"), pred.fields.get("meta.long"))
        row["meta_pred"] = list(p_meta)
        row["meta_correct"] = fields["meta.short"]["correct"] and fields["meta.long"]["correct"]
    if "meta.short" in expected and LEAF_NAMES[0] in expected:
        safe_leaves = [n for n in LEAF_NAMES if pred.fields.get(n) == "Safe"]
        row["model_safe_leaves"] = [n.split(".", 1)[1] for n in safe_leaves]
        chosen = f"leaf.{p_meta[0]}-{p_meta[1]}" if None not in p_meta else None
        row["tree_consistent"] = chosen is not None and chosen in safe_leaves
    if LEAF_NAMES[0] in expected:
        row["cf_correct"] = {n.split(".", 1)[1]: fields[n]["correct"] for n in LEAF_NAMES}

    # Trajectory: L2 and collisions.
    truth_traj = truth.fields.get(TRAJECTORY)
    expert_traj = labels.get("expert_future")
    traj = pred.fields.get(TRAJECTORY)
    row["trajectory_parsed"] = traj is not None
    used = traj if traj is not None else [(0.0, 0.0)] * len(M.WAYPOINT_TIMES_S)  # "stationary" fallback
    row["trajectory_pred"] = [list(p) for p in traj] if traj is not None else None
    row["trajectory_truth"] = [list(p) for p in truth_traj] if truth_traj is not None else None
    times = labels.get("waypoint_times_s") or list(M.WAYPOINT_TIMES_S)
    refs = {"l2": truth_traj if cfg["l2_reference"] == "target" else expert_traj,
            "l2_target": truth_traj, "l2_expert": expert_traj}
    for prefix, ref in refs.items():
        if ref is None:
            continue
        err = M.l2_per_waypoint(used, ref)
        row[f"{prefix}_per_waypoint"] = [round(float(e), 4) for e in err]
        for conv in cfg["l2_conventions"]:
            for h in cfg["horizons_s"]:
                row[f"{prefix}_{conv}@{_fmt_h(h)}"] = _round(M.l2_at_horizon(err, h, conv, times))
    ccfg = cfg["collision"]
    ego_lw = (labels.get("ego_size_m") or ccfg["default_ego_size_m"])[:2]
    actors = M.counted_actors(labels.get("actors_future") or [], ccfg["classes"], ccfg["vehicle_classes"], ccfg["include_static"])
    row["n_actors_counted"] = len(actors)
    row["n_actor_poses_extrapolated"] = int(sum(sum(bool(e) for e in (a.get("extrapolated") or [])) for a in actors))
    if traj is not None:
        steps, ids = M.collision_steps(traj, actors, ego_lw, ccfg["min_heading_step_m"])
    else:
        steps = np.full(len(times), bool(cfg["unparsed_collides"]))
        ids = [[] for _ in times]
    row["coll_steps"] = [bool(s) for s in steps]
    row["coll_actor_ids"] = ids
    for h in cfg["horizons_s"]:
        for agg, v in M.collision_aggregates(steps, h, times).items():
            row[f"coll_{agg}@{_fmt_h(h)}"] = v
    if truth_traj is not None:  # the target's own outcome under the same check, for reference
        t_steps, _ = M.collision_steps(truth_traj, actors, ego_lw, ccfg["min_heading_step_m"])
        row["target_coll_any@3s"] = float(t_steps[M.time_mask(times, 3.0)].any())
    return row


# ----------------------------------------------------------------------------------------------
# Aggregation


def _mean(values: Iterable[float]) -> float | None:
    vals = [float(v) for v in values]
    return float(np.mean(vals)) if vals else None


def summarize(rows: Sequence[dict[str, Any]], cfg: Any = None) -> dict[str, Any]:
    """Aggregate per-sample rows into the positive / negative / mixed summary."""
    cfg = metrics_config(cfg)
    variant = cfg["variant"]
    expected = VARIANT_FIELDS[variant]
    has_reasoning = any(n in expected for n in STAGE1 + STAGE2 + STAGE3 + LEAF_NAMES)
    out: dict[str, Any] = {}
    for subset in SUBSETS:
        sub = [r for r in rows if subset == "mixed" or r["subset"] == subset]
        s: dict[str, Any] = {"n": len(sub)}
        out[subset] = s
        if not sub:
            continue
        s["parse_failure_rate"] = _mean(not r["parse"]["json_ok"] for r in sub)
        s["schema_invalid_rate"] = _mean(not r["parse"]["schema_valid"] for r in sub)
        s["field_failure_rate"] = _mean(len(r["parse"]["failures"]) / len(expected) for r in sub)
        s["trajectory_failure_rate"] = _mean(not r["trajectory_parsed"] for r in sub)
        # Language.
        tot = sum(r["lang_total"] for r in sub)
        s["language_acc"] = (sum(r["lang_correct"] for r in sub) / tot) if (tot and has_reasoning) else None
        for stage in STAGES:
            c = sum(r["stage_correct"][stage][0] for r in sub)
            t = sum(r["stage_correct"][stage][1] for r in sub)
            s[f"language_acc/{stage}"] = c / t if t else None
        for name in expected:
            if name != TRAJECTORY:
                s[f"field_acc/{name}"] = _mean(r["fields"][name]["correct"] for r in sub)
        # Risk.
        if "risk.level" in expected:
            s["risk_acc"] = _mean(r["risk_correct"] for r in sub)
            unsafe = [r for r in sub if r["risk_truth"] == "Unsafe"]
            flagged = [r for r in sub if r.get("risk_pred") == "Unsafe"]
            s["n_unsafe_truth"] = len(unsafe)
            s["risk_recall"] = _mean(r["risk_pred"] == "Unsafe" for r in unsafe) if unsafe else None
            s["risk_precision"] = _mean(r["risk_truth"] == "Unsafe" for r in flagged) if flagged else None
        else:
            s["risk_acc"] = s["risk_recall"] = s["risk_precision"] = None
            s["n_unsafe_truth"] = sum(r["risk_truth"] == "Unsafe" for r in sub)
        # Counterfactual tree.
        if LEAF_NAMES[0] in expected:
            s["cf_acc"] = _mean(v for r in sub for v in r["cf_correct"].values())
            for leaf in LEAF_NAMES:
                key = leaf.split(".", 1)[1]
                s[f"cf_acc/{key}"] = _mean(r["cf_correct"][key] for r in sub)
        if "tree_consistent" in sub[0]:
            s["tree_consistency"] = _mean(r["tree_consistent"] for r in sub)
            any_safe = [r for r in sub if r["model_safe_leaves"]]
            s["no_safe_leaf_rate"] = 1.0 - len(any_safe) / len(sub)  # the model judged every leaf Unsafe (or none parsed)
            s["tree_consistency_when_any_safe"] = _mean(r["tree_consistent"] for r in any_safe) if any_safe else None
        if "meta_correct" in sub[0]:
            s["meta_action_acc"] = _mean(r["meta_correct"] for r in sub)
        # Trajectory.
        for prefix in ("l2", "l2_target", "l2_expert"):
            for conv in cfg["l2_conventions"]:
                for h in cfg["horizons_s"]:
                    key = f"{prefix}_{conv}@{_fmt_h(h)}"
                    vals = [r[key] for r in sub if key in r]
                    if vals:
                        s[key] = _mean(vals)
                    if prefix == "l2":
                        parsed = [r[key] for r in sub if key in r and r["trajectory_parsed"]]
                        s[f"{key}_parsed_only"] = _mean(parsed)
        for h in cfg["horizons_s"]:
            for agg in ("any", "step", "mean"):
                key = f"coll_{agg}@{_fmt_h(h)}"
                s[key] = _mean(r[key] for r in sub)
        tc = [r["target_coll_any@3s"] for r in sub if "target_coll_any@3s" in r]
        if tc:
            s["target_coll_any@3s"] = _mean(tc)
        s["n_actor_poses_extrapolated"] = int(sum(r["n_actor_poses_extrapolated"] for r in sub))
    return out


def conventions(cfg: dict[str, Any]) -> dict[str, str]:
    """Human-readable statement of every convention behind the summary's keys."""
    c = cfg["collision"]
    return {
        "l2_avg@T": "mean Euclidean error (m) over waypoints with time <= T (ST-P3 / VAD / OmniDrive); the paper's L2 columns",
        "l2_at@T": "Euclidean error (m) of the waypoint at exactly T (UniAD)",
        "l2_reference": f"'l2_*' keys measure against the {cfg['l2_reference']} trajectory; 'l2_target_*' against the "
                        "record's target trajectory, 'l2_expert_*' against the recorded (expert) future",
        "l2_*_parsed_only": "the same mean over samples whose trajectory parsed (diagnostic; the headline keeps every sample)",
        "unparsed": f"an unreadable trajectory counts with the '{cfg['unparsed_trajectory']}' fallback (all waypoints at the "
                    f"origin) for L2 and {'as a collision at every step' if cfg['unparsed_collides'] else 'as no collision'}; "
                    "unreadable fields count as wrong; nothing leaves a denominator",
        "coll_any@T": "fraction of samples whose ego box overlaps an actor's box at any waypoint <= T (OmniDrive); the paper's Coll.",
        "coll_step@T": "fraction of samples colliding at the waypoint at exactly T (UniAD per-step)",
        "coll_mean@T": "mean over samples of the fraction of waypoints <= T in collision (VAD / ST-P3)",
        "collision_boxes": f"ego box {c['default_ego_size_m'][0]} x {c['default_ego_size_m'][1]} m unless labels.ego_size_m; heading "
                           f"from consecutive waypoints (origin to first), previous heading kept for steps < {c['min_heading_step_m']} m; "
                           f"oriented-box overlap (touching counts) against {c['classes']} actors"
                           f"{'' if c['include_static'] else ' (static props excluded)'} at the same time",
        "actors_extrapolated": "other actors follow their recorded futures; past the end of a recording they are extrapolated "
                               "at constant velocity (labels.actors_future[].extrapolated)",
        "language_acc": "correct scored fields / scored fields over all samples (scene 3, critical object 4, risk 1, "
                        "9 leaves, meta-action 2, as far as the variant has them); N/A for variants without stages 1-4",
        "distance": f"critical-object distance correct within max({cfg['distance']['abs_tol_m']} m, "
                    f"{cfg['distance']['rel_tol'] * 100:g} %) of the truth",
        "risk": "Safe vs Unsafe at the analysis frame, Unsafe positive; recall N/A (null) when a subset has no Unsafe truth",
        "tree_consistency": "chosen meta-action is one of the leaves the model itself judged Safe (all samples; a sample "
                            "whose leaves are all Unsafe or unreadable is inconsistent); tree_consistency_when_any_safe: "
                            "over the samples with at least one leaf judged Safe; no_safe_leaf_rate: the rest",
        "rates": "rates and accuracies are fractions in [0, 1] in JSON, printed as %",
        "subsets": "positive = normal scenes (collision_scene false), negative = accident scenes, mixed = all",
    }


def score_generations(records: Sequence[Mapping[str, Any]], generations: Mapping[str, str] | Iterable[Mapping[str, Any]],
                      cfg: Any = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Score generation texts against records.

    Args:
        records: dataset records (docs/records.md), every one is scored.
        generations: ``{id: text}`` or an iterable of ``{"id", "text"}`` rows (later rows win).
            Records without a generation count as unparseable.
        cfg: the metrics config (``configs/eval/metrics/default.yaml`` keys; a dict, a DictConfig or
            None for the defaults). ``variant`` says which answer format the texts follow.

    Returns:
        ``(per_sample, summary)``: one row per record (every field, every metric), and
        ``{"variant", "n", "n_missing_generations", "subsets": {positive, negative, mixed}, "conventions",
        "notes", "metrics_config"}``.
    """
    mcfg = metrics_config(cfg)
    gens = dict(generations) if isinstance(generations, Mapping) else {g["id"]: g.get("text") for g in generations}
    rows = [score_sample(rec, gens.get(rec["id"]), mcfg) for rec in records]
    n_extra = len(set(gens) - {r["id"] for r in records})
    subsets = summarize(rows, mcfg)
    notes = [
        "Other actors past a recording's end are extrapolated at constant velocity "
        f"({subsets['mixed'].get('n_actor_poses_extrapolated', 0)} extrapolated actor poses among the counted actors).",
    ]
    if n_extra:
        notes.append(f"{n_extra} generation ids match no record and were ignored.")
    summary = {
        "variant": mcfg["variant"],
        "n": len(rows),
        "n_missing_generations": sum(not r["parse"]["generated"] for r in rows),
        "subsets": subsets,
        "conventions": conventions(mcfg),
        "notes": notes,
        "metrics_config": mcfg,
    }
    return rows, summary
