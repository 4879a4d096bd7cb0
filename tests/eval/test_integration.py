"""Simulate a few scenarios, build records with the real labeller, run the baselines through the scorer."""

from __future__ import annotations

import dataclasses
import json

import pytest

from ccot.eval.io import read_jsonl


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    sim_api = pytest.importorskip("ccot.sim.api", reason="ccot.sim not available")
    sim_config = pytest.importorskip("ccot.sim.config", reason="ccot.sim not available")
    build = pytest.importorskip("ccot.labels.build", reason="ccot.labels.build not available")
    from ccot.config import compose

    root = tmp_path_factory.mktemp("integration")
    cfg = dataclasses.replace(sim_config.SimConfig(), image_width=64, image_height=36, agents=("ego_vehicle",))
    sim_api.simulate(root / "sim", num_scenarios=4, seed=0, progress=False, cfg=cfg)
    build.build_dataset(compose("build", [f"data_root={root / 'sim'}", f"out_dir={root / 'data'}", "progress=false"]),
                        progress=False)
    records = read_jsonl(root / "data" / "train.jsonl") + read_jsonl(root / "data" / "val.jsonl")
    assert records, "the builder wrote no windows"
    return root, records


def test_baselines_on_built_records(built, tmp_path):
    from ccot.eval.baselines import BASELINES, run_baselines

    _, records = built
    summaries = run_baselines(records, tmp_path, BASELINES)
    by_id = {r["id"]: r for r in records}
    expert_rows = read_jsonl(tmp_path / "expert" / "per_sample.jsonl")
    assert len(expert_rows) == len(records)
    for row in expert_rows:
        labels = by_id[row["id"]]["labels"]
        assert row["l2_expert_avg@3s"] < 0.01  # the answer carries 2 decimals, labels.expert_future more
        if labels["target_source"] == "expert":
            assert row["l2_avg@3s"] == 0.0 and row["l2_at@3s"] == 0.0
        if row["coll_any@3s"]:  # an overlap at a waypoint is a TTC of 0 in the labeller's finer check
            assert not labels["expert_safe"], row["id"]
    for row in read_jsonl(tmp_path / "oracle" / "per_sample.jsonl"):
        sel = by_id[row["id"]]["labels"]["selected_leaf"]
        assert row["meta_pred"] == [sel["short"], sel["long"]] and row["meta_correct"]
        assert all(row["cf_correct"].values())
    for name in BASELINES:
        assert summaries[name]["subsets"]["mixed"]["parse_failure_rate"] == 0.0
    oracle = summaries["oracle"]["subsets"]["mixed"]
    assert oracle["language_acc"] == 1.0 and oracle["l2_avg@3s"] == 0.0
    json.dumps(summaries)  # serialisable
