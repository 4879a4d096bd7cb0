"""Model-free baselines graded by the same scorer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ccot.config import compose
from ccot.eval import baselines as B
from ccot.eval.io import read_generations, read_jsonl
from ccot.eval.parse import parse_generation
from ccot.eval.score import score_generations


def _score(records, name, **opts):
    gens = B.baseline_generations(records, name, **opts)
    return score_generations(records, {g["id"]: g["text"] for g in gens})


def test_every_baseline_writes_schema_valid_full_answers(records):
    for name in B.BASELINES:
        for g in B.baseline_generations(records, name):
            assert parse_generation(g["text"], "full").schema_valid, name


def test_expert_has_zero_l2_on_expert_windows_and_the_labellers_collision_outcome(records):
    rows, _ = _score(records, "expert")
    by_id = {r["id"]: r for r in records}
    assert {r["target_source"] for r in rows} == {"expert", "leaf"}
    for row in rows:
        labels = by_id[row["id"]]["labels"]
        if row["target_source"] == "expert":
            assert row["l2_avg@3s"] == 0.0 and row["l2_at@3s"] == 0.0 and row["l2_avg@1s"] == 0.0
        else:
            assert row["l2_avg@3s"] > 0.0
        assert row["l2_expert_avg@3s"] == 0.0
        assert row["coll_any@3s"] == float(not labels["expert_safe"])  # the fixtures' labeller tests these boxes


def test_oracle_reproduces_the_labels_meta_actions_and_tree(records):
    rows, s = _score(records, "oracle")
    for row, rec in zip(rows, records, strict=True):
        sel = rec["labels"]["selected_leaf"]
        assert row["meta_pred"] == [sel["short"], sel["long"]]
        assert row["meta_correct"] and all(row["cf_correct"].values())
    m = s["subsets"]["mixed"]
    assert m["language_acc"] == 1.0 and m["meta_action_acc"] == 1.0 and m["l2_avg@3s"] == 0.0


def test_constant_velocity_is_speed_times_time_straight(by_name):
    rec = by_name["neg_early"]  # 5 m/s
    t = B.constant_velocity(rec)
    np.testing.assert_allclose(t["action_planning"]["trajectory"], [[2.5 * k, 0.0] for k in range(1, 7)])
    assert t["action_planning"]["meta_action"] == {"short": "main", "long": "main"}
    hist = B.ego_history_from_prompt(rec)
    assert hist.shape == (16, 2) and tuple(hist[-1]) == (0.0, 0.0)
    np.testing.assert_allclose(B.constant_velocity(rec, cv_heading="history")["action_planning"]["trajectory"],
                               t["action_planning"]["trajectory"])
    with pytest.raises(ValueError):
        B.constant_velocity(rec, cv_heading="sideways")


def test_along_path_by_hand():
    path = np.array([[2.0, 0.0], [2.0, 2.0], [2.0, 4.0]])  # 2 m ahead, then left
    out = B.along_path(path, np.array([1.0, 2.0, 3.0, 6.0, 8.0]))
    np.testing.assert_allclose(out, [[1, 0], [2, 0], [2, 1], [2, 4], [2, 6]])  # past the end: last direction
    np.testing.assert_allclose(B.along_path(np.zeros((6, 2)), np.array([1.0, 2.0])), [[1, 0], [2, 0]])


def test_constant_speed_follows_the_recorded_path(by_name):
    rec = by_name["pos_follow"]
    rec["labels"]["expert_future"] = [[3.0, 0.0], [6.0, 0.0], [6.0, 3.0], [6.0, 6.0], [6.0, 9.0], [6.0, 12.0]]
    traj = B.constant_speed(rec)["action_planning"]["trajectory"]  # 8 m/s: 4, 8, ... 24 m of arc
    np.testing.assert_allclose(traj[:3], [[4.0, 0.0], [6.0, 2.0], [6.0, 6.0]])


def test_run_writes_each_baseline(records, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "val.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    out = tmp_path / "bl"
    cfg = compose("baselines", [f"dataset={data}", f"out_dir={out}"])
    assert B.run(cfg) == 0
    for name in B.BASELINES:
        assert len(read_generations(out / name / "generations.jsonl")) == 4
        assert len(read_jsonl(out / name / "per_sample.jsonl")) == 4
        s = json.loads((out / name / "summary.json").read_text())
        assert s["baseline"]["name"] == name
        assert (s["baseline"]["not_meaningful"] == []) == (name == "oracle")
    assert "| oracle |" in (out / "baselines.md").read_text()
