"""Scoring: hand-counted language accuracy, recall N/A, garbage counted wrong everywhere."""

from __future__ import annotations

import json

import pytest

from ccot.eval.score import metrics_config, score_generations, score_sample
from ccot.labels.prompt import answer_text


def _perfect(records, variant="full"):
    return {r["id"]: answer_text(r, variant) for r in records}


def test_perfect_answers_score_perfectly(records):
    rows, s = score_generations(records, _perfect(records))
    m = s["subsets"]["mixed"]
    assert m["n"] == 4 and m["parse_failure_rate"] == 0.0
    assert m["language_acc"] == 1.0 and m["risk_acc"] == 1.0 and m["risk_recall"] == 1.0
    assert m["l2_avg@3s"] == 0.0 and m["l2_at@1s"] == 0.0
    assert m["tree_consistency"] == 1.0 and m["cf_acc"] == 1.0 and m["meta_action_acc"] == 1.0
    assert m["coll_any@3s"] == 0.0  # the targets are collision-free
    assert all(r["lang_total"] == 19 for r in rows)


def test_recall_is_na_not_zero_without_unsafe_truth(records):
    _, s = score_generations(records, _perfect(records))
    assert s["subsets"]["positive"]["n_unsafe_truth"] == 0
    assert s["subsets"]["positive"]["risk_recall"] is None
    assert s["subsets"]["negative"]["risk_recall"] == 1.0


def test_language_accuracy_of_a_partially_parsed_output(by_name):
    rec = by_name["pos_follow"]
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
    # The broken trajectory: stationary fallback for L2 (truth 4, 8 m ahead at 0.5, 1.0 s), counted as a collision.
    assert not row["trajectory_parsed"]
    assert row["l2_avg@1s"] == pytest.approx(6.0) and row["l2_at@1s"] == pytest.approx(8.0)
    assert row["coll_any@3s"] == 1.0 and row["coll_mean@3s"] == 1.0


def test_garbage_is_wrong_in_every_metric_and_stays_in_the_denominator(records):
    gens = _perfect(records)
    neg = next(r for r in records if r["_fixture"] == "neg_cross")
    gens[neg["id"]] = "I cannot help with that."
    del gens[records[0]["id"]]  # a missing generation counts the same way
    rows, s = score_generations(records, gens)
    m = s["subsets"]["mixed"]
    assert m["n"] == 4
    assert m["parse_failure_rate"] == 0.5 and s["n_missing_generations"] == 1
    assert m["language_acc"] == pytest.approx(2 / 4)
    assert m["risk_acc"] == 0.5
    assert s["subsets"]["negative"]["risk_recall"] == 0.0  # the only Unsafe window was garbage
    assert m["coll_any@3s"] == 0.5 and m["tree_consistency"] == 0.5
    assert m["no_safe_leaf_rate"] == 0.5 and m["tree_consistency_when_any_safe"] == 1.0
    bad = next(r for r in rows if r["id"] == neg["id"])
    assert bad["lang_correct"] == 0 and not bad["risk_correct"] and not bad["meta_correct"]
    assert all(not c for c in bad["cf_correct"].values())
    assert bad["l2_avg@3s"] > 0 and bad["coll_steps"] == [True] * 6
    assert m["l2_avg@3s_parsed_only"] == 0.0 and m["l2_avg@3s"] > 0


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
    rec = by_name["pos_stopped"]  # truth: critical_objects == []
    assert score_sample(rec, answer_text(rec, "full"))["stage_correct"]["stage2_critical_object"] == [4, 4]
    obj = json.loads(answer_text(rec, "full"))
    obj["critical_objects"] = [{"id": 1, "category": "car", "position": "front", "distance_m": 5, "behavior": "x"}]
    assert score_sample(rec, json.dumps(obj))["stage_correct"]["stage2_critical_object"] == [0, 4]


def test_distance_tolerance_and_synonyms_in_scoring(by_name):
    rec = by_name["neg_cross"]  # distance 22.63 m: tolerance max(2, 3.39) m
    obj = json.loads(answer_text(rec, "full"))
    obj["critical_objects"][0]["distance_m"] = 25.9
    obj["scene_description"]["road_layout"] = "4-way intersection"
    obj["scene_description"]["weather"] = "Rainy"
    row = score_sample(rec, json.dumps(obj))
    assert row["fields"]["critical.distance_m"]["correct"]
    assert row["fields"]["scene.road_layout"]["correct"] and row["fields"]["scene.weather"]["correct"]
    obj["critical_objects"][0]["distance_m"] = 26.1
    assert not score_sample(rec, json.dumps(obj))["fields"]["critical.distance_m"]["correct"]


def test_collision_classes_option(by_name):
    rec = by_name["pos_stopped"]  # stopped ego, pedestrian 2.5 m ahead overlapping nothing ... at 2.5 m
    rec["labels"]["actors_future"][0]["poses"] = [[1.5, 0.0, 0.0]] * 6  # now overlapping the ego box
    text = answer_text(rec, "full")
    assert score_sample(rec, text)["coll_any@3s"] == 0.0  # vehicles only
    assert score_sample(rec, text, {"collision": {"classes": "all"}})["coll_any@3s"] == 1.0


def test_summary_states_conventions_and_extrapolation(records):
    _, s = score_generations(records, _perfect(records))
    assert "l2_avg@T" in s["conventions"] and "coll_any@T" in s["conventions"]
    assert any("extrapolated at constant velocity" in n for n in s["notes"])
    assert s["subsets"]["mixed"]["n_actor_poses_extrapolated"] == 2
    assert metrics_config()["l2_conventions"] == ["avg", "at"]
    with pytest.raises(ValueError):
        metrics_config({"l2_conventions": ["median"]})
