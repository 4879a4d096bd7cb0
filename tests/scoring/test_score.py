"""Scoring: exact aggregation against an independent computation, counted failures, groups, intervals."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from ccot.config import ConfigError
from ccot.jsonl import read_records
from ccot.labels.prompt import answer_text
from ccot.scoring.score import metrics_config, score_generations, score_sample

NO_SAFETY = {"safety": {"enabled": False}}


def _perfect(records, variant="full"):
    return {r["id"]: answer_text(r, variant) for r in records}


def test_perfect_answers_score_perfectly(records):
    rows, s = score_generations(records, _perfect(records))
    m = s["subsets"]["mixed"]
    assert m["n"] == 5 and m["parse_failure_rate"] == 0.0 and s["n_score_errors"] == 0
    assert m["language_acc"] == 1.0 and m["risk_acc"] == 1.0 and m["risk_recall"] == 1.0
    assert m["l2_avg@3s"] == 0.0 and m["l2_at@1s"] == 0.0
    assert m["cf_acc"] == 1.0 and m["meta_action_acc"] == 1.0
    safe_selected = [next(lf["safe"] for lf in r["labels"]["leaves"] if (lf["short"], lf["long"]) ==
                          (r["labels"]["selected_leaf"]["short"], r["labels"]["selected_leaf"]["long"])) for r in records]
    assert m["tree_consistency"] == pytest.approx(np.mean(safe_selected))  # a leaf_unsafe target is inconsistent
    assert all(r["lang_total"] == 19 for r in rows)
    # The target's own contact under the labeller's test: Unsafe-leaf targets touch, the others do not.
    for row, rec in zip(rows, records, strict=True):
        assert row["plan_contact"] == float(rec["labels"]["target_source"] == "leaf_unsafe"), rec["_fixture"]


def test_recall_is_na_not_zero_without_unsafe_truth(records):
    normal = [r for r in records if not r["collision_scene"]]
    for r in normal:
        r["target"]["risk_estimation"]["level"] = "Safe"
    _, s = score_generations(normal, _perfect(normal))
    assert s["subsets"]["positive"]["n_unsafe_truth"] == 0
    assert s["subsets"]["positive"]["risk_recall"] is None


def test_language_accuracy_of_a_partially_parsed_output(by_name):
    rec = by_name["normal_expert"]
    obj = json.loads(answer_text(rec, "full"))
    obj["scene_description"]["weather"] = "snow"  # wrong
    del obj["counterfactual_reasoning"]  # 9 leaves missing
    obj["action_planning"]["trajectory"] = [[1, 0]]  # broken
    row = score_sample(rec, json.dumps(obj))
    # scene 2/3 + critical 4/4 + risk 1/1 + leaves 0/9 + meta 2/2 = 9/19
    assert (row["lang_correct"], row["lang_total"]) == (9, 19)
    assert row["stage_correct"]["stage1_scene"] == [2, 3]
    assert row["stage_correct"]["stage4_counterfactual"] == [0, 9]
    assert row["risk_correct"] and row["meta_correct"]
    assert not row["tree_consistent"]  # no leaf judged Safe
    # The broken trajectory: stationary fallback for L2 (the truth's own distances), a collision at every step,
    # and zero in every safety score.
    truth = np.asarray(rec["target"]["action_planning"]["trajectory"])
    dist = np.hypot(truth[:, 0], truth[:, 1])
    assert not row["trajectory_parsed"]
    assert row["l2_avg@1s"] == pytest.approx(dist[:2].mean()) and row["l2_at@1s"] == pytest.approx(dist[1])
    assert row["coll_any@3s"] == 1.0 and row["coll_mean@3s"] == 1.0
    assert row["pdm_score_no_dac"] == 0.0 and row["plan_contact"] == 1.0


def test_garbage_is_wrong_in_every_metric_and_stays_in_the_denominator(records, by_name):
    gens = _perfect(records)
    bad_id = by_name["accident_leaf"]["id"]
    gens[bad_id] = "I cannot help with that."
    del gens[by_name["normal_expert"]["id"]]  # a missing generation counts the same way
    rows, s = score_generations(records, gens)
    m = s["subsets"]["mixed"]
    assert m["n"] == 5
    assert m["parse_failure_rate"] == pytest.approx(2 / 5) and s["n_missing_generations"] == 1
    assert m["language_acc"] == pytest.approx(3 / 5)
    assert m["risk_acc"] == pytest.approx(3 / 5)
    assert m["l2_avg@3s_parsed_only"] == 0.0 and m["l2_avg@3s"] > 0
    bad = next(r for r in rows if r["id"] == bad_id)
    assert bad["lang_correct"] == 0 and not bad["risk_correct"] and not bad["meta_correct"]
    assert all(not c for c in bad["cf_correct"].values())
    assert bad["coll_steps"] == [True] * 6 and bad["mitigation"] == 0.0


def test_wo_cot_has_no_language_or_risk(records):
    _, s = score_generations(records, _perfect(records, "wo_cot"), {"variant": "wo_cot"})
    m = s["subsets"]["mixed"]
    assert m["language_acc"] is None and m["risk_acc"] is None and m["risk_recall"] is None
    assert m["language_acc/stage5_meta_action"] == 1.0 and m["l2_avg@3s"] == 0.0
    assert "tree_consistency" not in m and "cf_acc" not in m


def test_wo_meta_and_wo_cf(records):
    _, s = score_generations(records, _perfect(records, "wo_meta"), {"variant": "wo_meta"})
    assert s["subsets"]["mixed"]["language_acc"] == 1.0 and "meta_action_acc" not in s["subsets"]["mixed"]
    rows, s = score_generations(records, _perfect(records, "wo_cf"), {"variant": "wo_cf"})
    assert rows[0]["lang_total"] == 10 and "cf_acc" not in s["subsets"]["mixed"]


def test_no_critical_object_is_right_only_when_there_is_none(by_name):
    rec = by_name["normal_expert"]
    rec["target"]["critical_objects"] = []
    assert score_sample(rec, answer_text(rec, "full"))["stage_correct"]["stage2_critical_object"] == [4, 4]
    obj = json.loads(answer_text(rec, "full"))
    obj["critical_objects"] = [{"id": 1, "category": "car", "position": "front", "distance_m": 5, "behavior": "x"}]
    assert score_sample(rec, json.dumps(obj))["stage_correct"]["stage2_critical_object"] == [0, 4]


def test_distance_tolerance_and_synonyms_in_scoring(by_name):
    rec = by_name["accident_leaf"]
    d = rec["target"]["critical_objects"][0]["distance_m"]
    tol = max(2.0, 0.15 * d)
    obj = json.loads(answer_text(rec, "full"))
    obj["critical_objects"][0]["distance_m"] = round(d + tol - 0.02, 2)
    obj["scene_description"]["road_layout"] = obj["scene_description"]["road_layout"].replace("-", " ").upper()
    row = score_sample(rec, json.dumps(obj))
    assert row["fields"]["critical.distance_m"]["correct"] and row["fields"]["scene.road_layout"]["correct"]
    obj["critical_objects"][0]["distance_m"] = round(d + tol + 0.02, 2)
    assert not score_sample(rec, json.dumps(obj))["fields"]["critical.distance_m"]["correct"]


def test_collision_classes_option(by_name):
    rec = by_name["normal_expert"]
    wp = rec["target"]["action_planning"]["trajectory"]
    ped = {"id": 999, "category": "pedestrian", "is_static": False, "size_m": [0.6, 0.6],
           "poses": [[x, y, 0.0] for x, y in wp], "extrapolated": [False] * 6, "counted": False,
           "follower": False, "state_t": None, "rollout": [[None] * 3] * 30}
    rec["labels"]["actors_future"].append(ped)  # on the ego's path at every waypoint
    text = answer_text(rec, "full")
    assert score_sample(rec, text, NO_SAFETY)["coll_any@3s"] == 0.0  # vehicles only
    row = score_sample(rec, text, {"collision": {"classes": "all"}, **NO_SAFETY})
    assert row["coll_any@3s"] == 1.0 and row["coll_actor_ids"][0] == [999]


def test_summary_states_conventions_protocol_and_extrapolation(records):
    _, s = score_generations(records, _perfect(records), dataset=None, split="val")
    assert "l2_avg@T" in s["conventions"] and "coll_any@T" in s["conventions"] and "mitigation" in s["conventions"]
    assert any("extrapolated at constant velocity" in n for n in s["notes"])
    card = s["protocol"]
    assert {"collision", "l2", "parse_failures", "metric_config_hash", "ccot_version", "ccot_commit", "dataset",
            "seeds", "comparable"} <= set(card)
    assert set(card["collision"]) >= {"box_placement", "ego_size", "heading_rule", "classes", "static_props", "gt_masking"}
    assert metrics_config()["l2_conventions"] == ["avg", "at"]
    with pytest.raises(ValueError):
        metrics_config({"l2_conventions": ["median"]})
    with pytest.raises(ConfigError, match="metrics.collision.include_static"):
        metrics_config({"collision": {"include_static": "no"}})


def test_corrupted_record_is_a_counted_score_error_not_a_crash(records):
    broken = copy.deepcopy(records[1])
    del broken["target"]
    broken2 = copy.deepcopy(records[2])
    broken2["labels"]["actors_future"][0]["poses"] = "garbage"
    broken3 = copy.deepcopy(records[4])
    broken3["labels"]["ego_size_m"] = [1.0]  # one number: once crashed the batch's stack instead of one row
    recs = [records[0], broken, broken2, records[3], broken3]
    rows, s = score_generations(recs, _perfect([records[0], records[3], broken3]))
    assert s["n"] == 5 and s["n_score_errors"] == 3
    assert [bool(r.get("score_error")) for r in rows] == [False, True, True, False, True]
    assert "KeyError" in rows[1]["score_error"] and s["subsets"]["mixed"]["n"] == 2
    assert "labels.ego_size_m" in rows[4]["score_error"]
    assert {e["id"] for e in s["score_errors"]} == {broken["id"], broken2["id"], broken3["id"]}


def test_duplicate_generation_ids_are_an_error(records):
    rows = [{"id": records[0]["id"], "text": "a"}, {"id": records[0]["id"], "text": "b"}]
    with pytest.raises(ValueError, match="duplicate id"):
        score_generations(records, rows)


def test_implausible_coordinates_are_rejected_and_counted(by_name):
    rec = by_name["normal_expert"]
    obj = json.loads(answer_text(rec, "full"))
    obj["action_planning"]["trajectory"][2] = [1e308, 0.0]
    rows, s = score_generations([rec], {rec["id"]: json.dumps(obj)})
    row = rows[0]
    assert not row["trajectory_parsed"] and row["trajectory_implausible"]
    assert "implausible" in row["parse"]["failures"]["trajectory"]
    assert s["n_implausible_trajectories"] == 1 and s["subsets"]["mixed"]["implausible_trajectory_rate"] == 1.0
    assert math.isfinite(row["l2_avg@3s"]) and row["coll_any@3s"] == 1.0


# ----------------------------------------------------------------------------------------------
# Exact aggregation: the summary equals an independent computation from the records


def _corners(x, y, yaw, length, width):
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x + c * dx - s * dy, y + s * dx + c * dy)
            for dx, dy in ((length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2), (length / 2, -width / 2))]


def _rects_overlap(a, b):
    """Independent oriented-rectangle test: project both corner sets on every edge normal."""
    for poly in (a, b):
        for k in range(4):
            (x1, y1), (x2, y2) = poly[k], poly[(k + 1) % 4]
            nx, ny = y2 - y1, x1 - x2
            pa = [nx * x + ny * y for x, y in a]
            pb = [nx * x + ny * y for x, y in b]
            if max(pa) < min(pb) - 1e-9 or max(pb) < min(pa) - 1e-9:
                return False
    return True


def _independent(records, trajs, texts_ok):
    """L2 and collision numbers computed from the records with plain Python (no ccot.eval code)."""
    l2_avg3, l2_at1, coll_any3, coll_mean3 = [], [], [], []
    for rec, traj, ok in zip(records, trajs, texts_ok, strict=True):
        truth = rec["target"]["action_planning"]["trajectory"]
        used = traj if ok else [[0.0, 0.0]] * 6
        err = [math.hypot(p[0] - t[0], p[1] - t[1]) for p, t in zip(used, truth, strict=True)]
        l2_avg3.append(sum(err) / 6)
        l2_at1.append(err[1])
        if not ok:
            coll_any3.append(1.0)
            coll_mean3.append(1.0)
            continue
        lw = rec["labels"]["ego_size_m"][:2]
        steps, heading, prev = [], 0.0, (0.0, 0.0)
        for k, (x, y) in enumerate(used):
            if math.hypot(x - prev[0], y - prev[1]) >= 0.5:
                heading = math.atan2(y - prev[1], x - prev[0])
            prev = (x, y)
            ego = _corners(x, y, heading, *lw)
            hit = False
            for a in rec["labels"]["actors_future"]:
                if a["category"] not in ("car", "van", "truck", "cyclist", "motorcycle"):
                    continue
                p = a["poses"][k]
                if p[0] is None:
                    continue
                if _rects_overlap(ego, _corners(p[0], p[1], p[2], *a["size_m"][:2])):
                    hit = True
            steps.append(hit)
        coll_any3.append(float(any(steps)))
        coll_mean3.append(sum(steps) / 6)
    return {"l2_avg@3s": sum(l2_avg3) / len(l2_avg3), "l2_at@1s": sum(l2_at1) / len(l2_at1),
            "coll_any@3s": sum(coll_any3) / len(coll_any3), "coll_mean@3s": sum(coll_mean3) / len(coll_mean3)}


def test_rescoring_crafted_generations_equals_an_independent_computation(records, tmp_path):
    rng = np.random.default_rng(7)
    texts, trajs, ok, lang_c, lang_t = {}, [], [], 0, 0
    for k, rec in enumerate(records):
        obj = json.loads(answer_text(rec, "full"))
        traj = (np.asarray(obj["action_planning"]["trajectory"]) * rng.uniform(0.6, 1.4)
                + rng.normal(0, 0.7, (6, 2))).round(2).tolist()
        obj["action_planning"]["trajectory"] = traj
        wrong = k % 3  # k % 3 scene fields made wrong
        for f in ("weather", "time_of_day", "road_layout")[:wrong]:
            obj["scene_description"][f] = "not " + str(obj["scene_description"][f])
        texts[rec["id"]] = json.dumps(obj) if k != 3 else "no answer"
        trajs.append(traj)
        ok.append(k != 3)
        lang_t += 19
        lang_c += 0 if k == 3 else 19 - wrong
    from ccot.eval.report import score_and_write

    rows, s = score_and_write(records, texts, tmp_path, {}, dataset=None)
    m = s["subsets"]["mixed"]
    ind = _independent(records, trajs, ok)
    for key, value in ind.items():
        assert abs(m[key] - value) <= 1e-9, key
    assert abs(m["language_acc"] - lang_c / lang_t) <= 1e-9
    assert abs(m["parse_failure_rate"] - 1 / 5) <= 1e-9
    # per_sample.jsonl keeps full precision: its values re-average to the summary exactly.
    back = read_records(tmp_path / "per_sample.jsonl")
    assert back[0]["l2_avg@3s"] == rows[0]["l2_avg@3s"]
    assert abs(np.mean([r["l2_avg@3s"] for r in back]) - m["l2_avg@3s"]) <= 1e-12
    assert abs(np.mean([r["pdm_score_no_dac"] for r in back]) - m["pdm_score_no_dac"]) <= 1e-12
    stats = json.loads((tmp_path / "scene_stats.json").read_text())
    assert len(stats["mixed"]["scenes"]) == len({r["scenario"] for r in records})


def test_groups_and_intervals(records):
    rows, s = score_generations(records, _perfect(records))
    g = s["groups"]
    assert g["target_source=expert"]["n"] == sum(r["labels"]["target_source"] == "expert" for r in records)
    assert g["target_source=leaf_unsafe"]["n"] == sum(r["labels"]["target_source"] == "leaf_unsafe" for r in records)
    tti = [r["labels"]["time_to_impact_s"] for r in records if r["collision_scene"]]
    assert g["time_to_impact=0-1s"]["n"] == sum(t < 1 for t in tti)
    assert g["time_to_impact=2-3s"]["n"] == sum(2 <= t <= 3 for t in tti)
    assert g["target_source=leaf_unsafe"]["plan_contact_rate"] == 1.0
    ci = s["subsets"]["mixed"]["ci95"]
    lo, hi = ci["l2_expert_avg@3s"]
    assert lo <= s["subsets"]["mixed"]["l2_expert_avg@3s"] <= hi
    assert ci["language_acc"] == [1.0, 1.0]
