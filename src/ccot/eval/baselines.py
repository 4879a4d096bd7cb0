"""``ccot baselines``: model-free planners written as generations and graded by the same scorer.

Each baseline turns a record into a ``full``-variant answer (``target_to_json``), so the parser
and every metric treat it exactly like a model. What each one emits:

| baseline | trajectory | meta-action | stages 1-4 (scene, critical object, risk, leaves) |
|---|---|---|---|
| ``expert`` | ``labels.expert_future`` (the recorded future) | the leaf nearest the expert future (``labels.leaves[].mean_l2_to_expert_m``) | copied from the target |
| ``constant_velocity`` | ``labels.ego_speed_mps`` (speed at t, history-available) straight ahead (or along the last history step, ``cv_heading=history``) | ``main, main`` | copied from the target |
| ``constant_speed`` | speed at t along the recorded path (privileged: it knows the path, not the speed profile) | ``main, main`` | copied from the target |
| ``oracle`` | the target's (the labeller's selected leaf, or the expert future when it is Safe) | ``labels.selected_leaf`` | scene, critical object and risk from the target; leaves from ``labels.leaves`` (Safe = ``safe``) |

Stages 1-4 are copied only so that the answer parses; for every baseline but the oracle the
language, risk and counterfactual metrics are therefore *not meaningful* (they measure the copy)
and ``summary.json`` says so (``baseline.not_meaningful``). The oracle is the labeller's own
tree and selection: an upper bound for the meta-action route and a consistency check of the
scorer (meta-action accuracy 100 %). On windows whose target came from the expert
(``labels.target_source == "expert"``) the expert's L2 is 0.

Writes ``OUT/<baseline>/{generations.jsonl, per_sample.jsonl, summary.json}`` and ``OUT/baselines.md``.
"""

from __future__ import annotations

import copy
import logging
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from ccot.eval.io import load_records, write_json, write_jsonl
from ccot.eval.metrics import WAYPOINT_TIMES_S
from ccot.labels.schema import LEAF_ORDER, target_to_json

log = logging.getLogger(__name__)

BASELINES = ("expert", "constant_velocity", "constant_speed", "oracle")
NOT_MEANINGFUL = ["language_acc", "language_acc/stage1_scene", "language_acc/stage2_critical_object",
                  "language_acc/stage3_risk", "language_acc/stage4_counterfactual", "risk_acc", "risk_recall",
                  "risk_precision", "cf_acc"]
_EGO_HISTORY = re.compile(r"Ego \(speed now [-0-9.]+ m/s\): (\[.*?\]\])")


def _times(record: dict[str, Any]) -> np.ndarray:
    return np.asarray(record.get("labels", {}).get("waypoint_times_s") or WAYPOINT_TIMES_S, dtype=np.float64)


def _with_plan(record: dict[str, Any], meta: tuple[str, str], trajectory) -> dict[str, Any]:
    target = copy.deepcopy(record["target"])
    target["action_planning"] = {"meta_action": {"short": meta[0], "long": meta[1]},
                                 "trajectory": [[float(x), float(y)] for x, y in np.asarray(trajectory).reshape(-1, 2)]}
    return target


def ego_history_from_prompt(record: dict[str, Any]) -> np.ndarray | None:
    """The ego history trajectory (H, 2) printed in the record's user text, or None."""
    for m in record.get("messages", []):
        if m.get("role") != "user":
            continue
        for it in m.get("content", []):
            hit = _EGO_HISTORY.search(it.get("text", "")) if it.get("type") == "text" else None
            if hit:
                pts = re.findall(r"\[(-?[0-9.]+), (-?[0-9.]+)\]", hit.group(1))
                return np.array([[float(x), float(y)] for x, y in pts]) if pts else None
    return None


def expert(record: dict[str, Any], **_: Any) -> dict[str, Any]:
    """The recorded future; meta-action = the leaf nearest to it."""
    labels = record["labels"]
    leaves = labels.get("leaves") or []
    if leaves:
        best = min(leaves, key=lambda lf: float("inf") if lf.get("mean_l2_to_expert_m") is None else lf["mean_l2_to_expert_m"])
        meta = (best["short"], best["long"])
    else:
        meta = ("main", "main")
    return _with_plan(record, meta, labels["expert_future"])


def constant_velocity(record: dict[str, Any], cv_heading: str = "straight", **_: Any) -> dict[str, Any]:
    """Speed at t kept for 3 s, straight ahead (ego frame +x) or along the last history step."""
    v = float(record["labels"]["ego_speed_mps"])
    direction = np.array([1.0, 0.0])
    if cv_heading == "history":
        hist = ego_history_from_prompt(record)
        if hist is not None and len(hist) >= 2:
            d = hist[-1] - hist[-2]
            if np.hypot(*d) > 1e-6:
                direction = d / np.hypot(*d)
    elif cv_heading != "straight":
        raise ValueError(f"cv_heading must be 'straight' or 'history', got {cv_heading!r}")
    traj = v * _times(record)[:, None] * direction[None, :]
    return _with_plan(record, ("main", "main"), traj)


def along_path(path: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``distances`` along the polyline (0, 0) -> ``path``; past its end the
    last segment's direction is extended (straight ahead when the path has no length)."""
    pts = np.vstack([[0.0, 0.0], np.asarray(path, dtype=np.float64).reshape(-1, 2)])
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-6
    if not keep.any():
        return np.column_stack([distances, np.zeros_like(distances)])
    pts = np.vstack([pts[:1], pts[1:][keep]])
    seg, seg_len = seg[keep], seg_len[keep]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    out = np.empty((len(distances), 2))
    for i, s in enumerate(distances):
        if s >= cum[-1]:
            out[i] = pts[-1] + (s - cum[-1]) * seg[-1] / seg_len[-1]
        else:
            k = int(np.searchsorted(cum, s, side="right") - 1)
            out[i] = pts[k] + (s - cum[k]) * seg[k] / seg_len[k]
    return out


def constant_speed(record: dict[str, Any], **_: Any) -> dict[str, Any]:
    """Speed at t along the recorded path (``labels.expert_future``)."""
    v = float(record["labels"]["ego_speed_mps"])
    traj = along_path(np.asarray(record["labels"]["expert_future"]), v * _times(record))
    return _with_plan(record, ("main", "main"), traj)


def oracle(record: dict[str, Any], **_: Any) -> dict[str, Any]:
    """The labeller's own tree (``labels.leaves``) and selection (``labels.selected_leaf``)."""
    labels = record["labels"]
    target = copy.deepcopy(record["target"])
    by_pair = {(lf["short"], lf["long"]): lf for lf in labels["leaves"]}
    target["counterfactual_reasoning"] = [
        {"short": s, "long": lo, "outcome": "Safe" if by_pair[(s, lo)]["safe"] else "Unsafe",
         "min_ttc_s": by_pair[(s, lo)].get("min_ttc_s")} for s, lo in LEAF_ORDER
    ]
    sel = labels["selected_leaf"]
    target["action_planning"] = {"meta_action": {"short": sel["short"], "long": sel["long"]},
                                 "trajectory": record["target"]["action_planning"]["trajectory"]}
    return target


PLANNERS: dict[str, Callable[..., dict[str, Any]]] = {
    "expert": expert,
    "constant_velocity": constant_velocity,
    "constant_speed": constant_speed,
    "oracle": oracle,
}
DESCRIPTIONS = {
    "expert": "recorded future; meta-action = nearest leaf; stages 1-4 copied from the target",
    "constant_velocity": "speed at t straight ahead, main-main; stages 1-4 copied from the target",
    "constant_speed": "speed at t along the recorded path, main-main; stages 1-4 copied from the target",
    "oracle": "the labeller's tree and selection (target trajectory); an upper bound",
}


def baseline_generations(records: list[dict[str, Any]], name: str, **options: Any) -> list[dict[str, str]]:
    """``[{"id", "text"}]`` of baseline ``name`` for every record (full-variant JSON)."""
    if name not in PLANNERS:
        raise ValueError(f"unknown baseline {name!r}; expected one of {list(PLANNERS)}")
    return [{"id": r["id"], "text": target_to_json(PLANNERS[name](r, **options), "full")} for r in records]


def run_baselines(records: list[dict[str, Any]], out_dir: str | Path, names=BASELINES, mcfg: dict[str, Any] | None = None,
                  **options: Any) -> dict[str, dict[str, Any]]:
    """Write and score each baseline under ``out_dir/<name>/``; returns ``{name: summary}``."""
    from ccot.eval.evaluate import score_and_write

    mcfg = dict(mcfg or {})
    mcfg["variant"] = "full"
    out = Path(out_dir)
    summaries = {}
    for name in names:
        gens = baseline_generations(records, name, **options)
        write_jsonl(out / name / "generations.jsonl", gens)
        info = {"mode": "baseline", "baseline": name, "label": name}
        _, summary = score_and_write(records, {g["id"]: g["text"] for g in gens}, out / name, mcfg, info)
        summary["baseline"] = {"name": name, "description": DESCRIPTIONS[name],
                               "not_meaningful": [] if name == "oracle" else NOT_MEANINGFUL}
        write_json(out / name / "summary.json", summary)
        summaries[name] = summary
    return summaries


def baselines_markdown(summaries: dict[str, dict[str, Any]], subset: str = "mixed") -> str:
    cols = [("Lang. acc", "language_acc", "pct"), ("Risk acc", "risk_acc", "pct"), ("Risk rec.", "risk_recall", "pct"),
            ("Meta acc", "meta_action_acc", "pct"), ("Tree cons.", "tree_consistency", "pct"),
            ("L2 avg@1s (m)", "l2_avg@1s", "m"), ("L2 avg@3s (m)", "l2_avg@3s", "m"),
            ("L2 at@3s (m)", "l2_at@3s", "m"), ("Coll any@3s", "coll_any@3s", "pct"),
            ("Coll step@3s", "coll_step@3s", "pct"), ("Coll mean@3s", "coll_mean@3s", "pct")]
    lines = [f"Baselines ({subset} samples; * = copied from the labels, not meaningful)", "",
             "| Baseline | " + " | ".join(c[0] for c in cols) + " |", "|---|" + "---:|" * len(cols)]
    for name, s in summaries.items():
        sub = s["subsets"][subset]
        bad = set(s.get("baseline", {}).get("not_meaningful", []))
        cells = []
        for _, key, kind in cols:
            v = sub.get(key)
            txt = "N/A" if v is None else (f"{100 * v:.1f}" if kind == "pct" else f"{v:.2f}")
            cells.append(txt + ("*" if key in bad and v is not None else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(cfg: DictConfig) -> int:
    """Write and score the model-free baselines (dataset=DIR out_dir=OUT baselines=[...])."""
    from ccot.eval.evaluate import metrics_cfg_of

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    records = load_records(cfg.dataset, cfg.split, cfg.get("limit"))
    names = list(cfg.baselines)
    summaries = run_baselines(records, cfg.out_dir, names, metrics_cfg_of(cfg), cv_heading=str(cfg.cv_heading))
    md = baselines_markdown(summaries)
    Path(cfg.out_dir, "baselines.md").write_text(md, encoding="utf-8")
    print(md)
    print("Other actors past a recording's end are extrapolated at constant velocity.")
    return 0
