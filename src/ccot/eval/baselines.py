"""``ccot baselines``: model-free planners written as generations and graded by the same scorer.

Each baseline turns a record into a ``full``-variant answer (``target_to_json``), so the parser
and every metric treat it exactly like a model. The *blind* ones see only what the record's
``inputs`` block holds about the ego (its history and speed), never the images, actors or labels;
they belong beside every model in Table 1 (how much of open-loop L2 the ego's own motion explains).

| baseline | sees | trajectory | meta-action |
|---|---|---|---|
| ``constant_velocity`` | inputs (blind) | the speed at t kept for 3 s, straight ahead (``heading=history``: along the last history step) | ``main, main`` |
| ``constant_acceleration`` | inputs (blind) | the acceleration of the last ``ca_window_s`` of history kept (speed floored at 0) | ``main, main`` |
| ``ego_mlp`` | inputs (blind) | an AD-MLP-style MLP on the ego history and speed, trained on the train split (:mod:`ccot.eval.ego_mlp`) | ``main, main`` |
| ``constant_speed`` | inputs + recorded path (privileged) | the speed at t along the recorded path | ``main, main`` |
| ``expert`` | labels (privileged) | ``labels.expert_future`` (the recorded future) | the leaf whose distance profile is nearest the expert future's |
| ``oracle`` | labels (privileged) | the target's (the labeller's selected leaf, or the expert future when it is Safe) | ``labels.selected_leaf`` |

Stages 1-4 are copied from the target only so that the answer parses; for every baseline but the
oracle the language, risk and counterfactual metrics are therefore *not meaningful* (they measure
the copy) and ``summary.json`` says so (``baseline.not_meaningful``); the reward leaves the copied terms
out of their total (:data:`COPIED_REWARD_TERMS`, listed in each reward block's ``copied`` and in
``summary.reward.copied``), so a baseline's total rates its plan alone, on the reward's full scale
(the other terms renormalised). The oracle is the labeller's
own tree and selection: an upper bound for the meta-action route and a consistency check of the
scorer (meta-action accuracy 100 %).

Writes ``OUT/<baseline>/{generations.jsonl, per_sample.jsonl, summary.json, scene_stats.json}``,
``OUT/ego_mlp/model.json`` and ``OUT/baselines.md``.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from ccot.config_models import BaselinesConfig
from ccot.constants import DT_S, WAYPOINT_TIMES_S
from ccot.eval.ego_mlp import EgoMLPConfig, train_ego_mlp
from ccot.eval.io import load_records, write_json, write_jsonl
from ccot.labels.inputs import record_window_input
from ccot.labels.schema import LEAF_ORDER, leaves_in_order, target_to_json
from ccot.labels.tree import distance_profiles, profile_distances
from ccot.scoring.reward import REASONING_TERMS

log = logging.getLogger(__name__)

BASELINES = ("expert", "constant_velocity", "constant_acceleration", "ego_mlp", "constant_speed", "oracle")
BLIND = ("constant_velocity", "constant_acceleration", "ego_mlp")
COPIED_REWARD_TERMS = REASONING_TERMS  # stages 1-4 copied from the target: risk, critical object, scene, leaves, ...
NOT_MEANINGFUL = ["language_acc", "language_acc/stage1_scene", "language_acc/stage2_critical_object",
                  "language_acc/stage3_risk", "language_acc/stage4_counterfactual", "risk_acc", "risk_recall",
                  "risk_precision", "cf_acc"]


def _times(record: dict[str, Any]) -> np.ndarray:
    return np.asarray(record.get("labels", {}).get("waypoint_times_s") or WAYPOINT_TIMES_S, dtype=np.float64)


def _with_plan(record: dict[str, Any], meta: tuple[str, str], trajectory) -> dict[str, Any]:
    target = copy.deepcopy(record["target"])
    target["action_planning"] = {"meta_action": {"short": meta[0], "long": meta[1]},
                                 "trajectory": [[float(x), float(y)] for x, y in np.asarray(trajectory).reshape(-1, 2)]}
    return target


def ego_history(record: dict[str, Any]) -> np.ndarray:
    """(H, 2) the ego history positions the prompt shows, from the record's ``inputs`` block."""
    return record_window_input(record).ego_xy


def _direction(record: dict[str, Any], heading: str) -> np.ndarray:
    if heading == "straight":
        return np.array([1.0, 0.0])
    if heading != "history":
        raise ValueError(f"heading must be 'straight' or 'history', got {heading!r}")
    hist = ego_history(record)
    if len(hist) >= 2:
        d = hist[-1] - hist[-2]
        if np.hypot(*d) > 1e-6:
            return d / np.hypot(*d)
    return np.array([1.0, 0.0])


def expert(record: dict[str, Any], **_: Any) -> dict[str, Any]:
    """The recorded future; meta-action = the leaf whose distance profile is nearest its own (the
    consistency classifier's nearest leaf, ``ccot.labels.tree.profile_distances``; ties to the tree order)."""
    labels = record["labels"]
    traj = np.asarray(labels["expert_future"], dtype=np.float64)
    meta = ("main", "main")
    try:
        leaves = leaves_in_order(labels) if labels.get("leaves") else None
    except KeyError:  # an incomplete tree: main/main
        leaves = None
    if leaves is not None:
        d = profile_distances(distance_profiles(np.round(traj, 2)),  # the profile of the waypoints the answer writes
                              distance_profiles(np.array([lf["waypoints"] for lf in leaves])))
        meta = LEAF_ORDER[int(np.argmin(d))]
    return _with_plan(record, meta, traj)


def constant_velocity(record: dict[str, Any], cv_heading: str = "straight", **_: Any) -> dict[str, Any]:
    """The speed at t (``inputs.ego_speed_mps``) kept for 3 s, straight ahead or along the last history step."""
    v = float(record_window_input(record).ego_speed_mps)
    traj = v * _times(record)[:, None] * _direction(record, cv_heading)[None, :]
    return _with_plan(record, ("main", "main"), traj)


def history_acceleration(record: dict[str, Any], window_s: float = 0.5) -> float:
    """[m/s^2] mean acceleration over the last ``window_s`` of the ego history (``inputs``)."""
    w = record_window_input(record)
    n = max(1, min(len(w.ego_speed) - 1, int(round(window_s / DT_S))))
    dt = float(w.history_times_s[-1] - w.history_times_s[-1 - n])
    return float((w.ego_speed[-1] - w.ego_speed[-1 - n]) / dt) if dt > 0 else 0.0


def constant_acceleration(record: dict[str, Any], cv_heading: str = "straight", ca_window_s: float = 0.5,
                          **_: Any) -> dict[str, Any]:
    """The history's last acceleration kept for 3 s (a braking ego stops and stays), speed at t from ``inputs``."""
    v0 = float(record_window_input(record).ego_speed_mps)
    a = history_acceleration(record, ca_window_s)
    t = _times(record)
    if a < 0 and v0 > 0:
        t_stop = -v0 / a
        s = np.where(t < t_stop, v0 * t + 0.5 * a * t * t, v0 * t_stop + 0.5 * a * t_stop * t_stop)
    elif a < 0:
        s = np.zeros_like(t)
    else:
        s = v0 * t + 0.5 * a * t * t
    return _with_plan(record, ("main", "main"), s[:, None] * _direction(record, cv_heading)[None, :])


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
    d = np.asarray(distances, dtype=np.float64)
    k = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(seg) - 1)
    return pts[k] + (d - cum[k])[:, None] * seg[k] / seg_len[k][:, None]


def constant_speed(record: dict[str, Any], **_: Any) -> dict[str, Any]:
    """Speed at t along the recorded path (``labels.expert_future``): privileged (it knows the path)."""
    v = float(record_window_input(record).ego_speed_mps)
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
    "constant_acceleration": constant_acceleration,
    "constant_speed": constant_speed,
    "oracle": oracle,
}
DESCRIPTIONS = {
    "expert": "recorded future; meta-action = nearest leaf; stages 1-4 copied from the target (privileged)",
    "constant_velocity": "blind: speed at t kept, main-main; stages 1-4 copied from the target",
    "constant_acceleration": "blind: the last 0.5 s of history's acceleration kept, main-main; stages 1-4 copied",
    "ego_mlp": "blind: AD-MLP-style MLP on the ego history and speed (train split); stages 1-4 copied",
    "constant_speed": "speed at t along the recorded path (privileged: the path), main-main; stages 1-4 copied",
    "oracle": "the labeller's tree and selection (target trajectory); an upper bound",
}


def baseline_generations(records: list[dict[str, Any]], name: str, *, ego_mlp=None, **options: Any) -> list[dict[str, str]]:
    """``[{"id", "text"}]`` of baseline ``name`` for every record (full-variant JSON).

    Args:
        ego_mlp: the trained :class:`ccot.eval.ego_mlp.EgoMLP` (required for ``name="ego_mlp"``).
    """
    if name == "ego_mlp":
        if ego_mlp is None:
            raise ValueError("baseline ego_mlp needs a trained model (train_ego_mlp on the train split)")
        pred = ego_mlp.predict(records)
        return [{"id": r["id"], "text": target_to_json(_with_plan(r, ("main", "main"), p), "full")}
                for r, p in zip(records, pred, strict=True)]
    if name not in PLANNERS:
        raise ValueError(f"unknown baseline {name!r}; expected one of {list(BASELINES)}")
    return [{"id": r["id"], "text": target_to_json(PLANNERS[name](r, **options), "full")} for r in records]


def run_baselines(records: list[dict[str, Any]], out_dir: str | Path, names: Sequence[str] = BASELINES,
                  mcfg: dict[str, Any] | None = None, *, train_records: Sequence[dict[str, Any]] | None = None,
                  ego_mlp_cfg: EgoMLPConfig | None = None, dataset: str | Path | None = None, split: str | None = None,
                  reward: Any = None, agents: Mapping[str, Any] | None = None,
                  **options: Any) -> dict[str, dict[str, Any]]:
    """Write and score each baseline under ``out_dir/<name>/``; returns ``{name: summary}``.

    ``agents``: the contact test's agents (default: the dataset's); ``options`` go to :func:`baseline_generations`.
    """
    from ccot.eval.report import score_and_write
    from ccot.scoring.prepare import prepare_records
    from ccot.scoring.protocol import labeller_agents, resolve_metrics
    from ccot.scoring.reward import load_reward_weights, with_copied

    mcfg_d = dict(mcfg or {})
    mcfg_d["variant"] = "full"
    metrics = resolve_metrics(mcfg_d)
    prepared = prepare_records(records, metrics)  # once for every baseline
    reward = load_reward_weights(reward)
    if agents is None:
        agents = labeller_agents(dataset)
    out = Path(out_dir)
    model = None
    if "ego_mlp" in names:
        model = train_ego_mlp(list(train_records or []), ego_mlp_cfg)
        write_json(out / "ego_mlp" / "model.json", model.describe())
    summaries = {}
    for name in names:
        gens = baseline_generations(records, name, ego_mlp=model, **options)
        write_jsonl(out / name / "generations.jsonl", gens)
        info = {"mode": "baseline", "baseline": name, "label": name}
        seeds = [model.cfg.seed] if name == "ego_mlp" and model is not None else []
        _, summary = score_and_write(records, {g["id"]: g["text"] for g in gens}, out / name, metrics, info,
                                     dataset=dataset, split=split, seeds=seeds, prepared=prepared,
                                     reward=reward if name == "oracle" else with_copied(reward, COPIED_REWARD_TERMS),
                                     agents=agents)
        summary["baseline"] = {"name": name, "description": DESCRIPTIONS[name], "blind": name in BLIND,
                               "privileged": name not in BLIND,
                               "not_meaningful": [] if name == "oracle" else NOT_MEANINGFUL}
        write_json(out / name / "summary.json", summary)
        summaries[name] = summary
    return summaries


def baselines_markdown(summaries: dict[str, dict[str, Any]], subset: str = "mixed") -> str:
    cols = [("Lang. acc", "language_acc", "pct"), ("Risk acc", "risk_acc", "pct"), ("Meta acc", "meta_action_acc", "pct"),
            ("L2 avg@1s (m)", "l2_avg@1s", "m"), ("L2 avg@3s (m)", "l2_avg@3s", "m"),
            ("Coll any@3s", "coll_any@3s", "pct"), ("Contact", "plan_contact_rate", "pct"),
            ("Mitig. (0-5)", "mitigation", "s"), ("PDMS w/o DAC", "pdm_score_no_dac", "s")]
    lines = [f"Baselines ({subset} samples; * = copied from the labels, not meaningful; blind = sees only the ego's "
             "history and speed; Reward = mean reward total, p = its plan terms only: the copied terms are left out and "
             "the others renormalised)", "",
             "| Baseline | Blind | " + " | ".join(c[0] for c in cols) + " | Reward |", "|---|---|" + "---:|" * (len(cols) + 1)]
    for name, s in summaries.items():
        sub = s["subsets"][subset]
        bad = set(s.get("baseline", {}).get("not_meaningful", []))
        cells = []
        for _, key, kind in cols:
            v = sub.get(key)
            txt = "N/A" if v is None else (f"{100 * v:.1f}" if kind == "pct" else f"{v:.2f}")
            cells.append(txt + ("*" if key in bad and v is not None else ""))
        total = ((s.get("reward") or {}).get("subsets") or {}).get(subset, {}).get("total")
        copied = bool((s.get("reward") or {}).get("copied"))
        cells.append("N/A" if total is None else f"{total:.2f}" + (" p" if copied else ""))
        blind = "yes" if s.get("baseline", {}).get("blind") else "no"
        lines.append(f"| {name} | {blind} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(cfg: DictConfig) -> int:
    """Write and score the model-free baselines (dataset=DIR out_dir=OUT baselines=[...])."""
    from ccot.config import validate_command_config
    from ccot.outputs import main_process_lock, refuse_several_processes

    bc = validate_command_config(cfg, BaselinesConfig)  # the one validated config every step below reads
    refuse_several_processes("baselines", "the baselines load no model; run `ccot baselines ...` without "
                                          "accelerate launch / torchrun")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with main_process_lock(Path(bc.out_dir), "baselines"):  # a second run into the folder fails at once
        return _run_locked(bc)


def _run_locked(bc: BaselinesConfig) -> int:
    from ccot.config import validate_config
    from ccot.eval.report import metrics_cfg_of
    from ccot.experiment import check_dataset
    from ccot.scoring.protocol import labeller_agents
    from ccot.scoring.reward import load_reward_weights
    from ccot.versions import check_versions

    check_dataset({"comparison": bc.comparison}, bc.dataset)  # experiment=paper: the comparison's labeller
    names = list(bc.baselines)
    mlp_cfg = validate_config(bc.ego_mlp, EgoMLPConfig, "ego_mlp.")
    reward = load_reward_weights(bc.reward)
    records = load_records(bc.dataset, bc.split, bc.limit)
    check_versions(records, bc.dataset, bc.strict_versions, "baselines")
    train = load_records(bc.dataset, bc.train_split) if "ego_mlp" in names else None
    summaries = run_baselines(records, bc.out_dir, names, metrics_cfg_of(bc.metrics, None, bc.comparison),
                              train_records=train, ego_mlp_cfg=mlp_cfg, dataset=bc.dataset, split=str(bc.split),
                              reward=reward, agents=labeller_agents(bc.dataset), cv_heading=bc.cv_heading,
                              ca_window_s=bc.ca_window_s)
    md = baselines_markdown(summaries)
    Path(bc.out_dir, "baselines.md").write_text(md, encoding="utf-8")
    print(md)
    print("Other actors past a recording's end are extrapolated at constant velocity.")
    return 0
