"""`ccot demo` on a reduced config: every stage runs, every promised output exists."""

from __future__ import annotations

import json

from ccot.cli import main


def test_demo_smoke(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", f"out_dir={out}", "num_scenarios=4", "train_max_steps=2", "max_new_tokens=32", "viz_limit=2"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "random-initialised" in printed and "ccot demo finished" in printed
    for rel in ("sim/train.txt", "dataset/train.jsonl", "dataset/val.jsonl", "dataset/manifest.json",
                "train/adapter_model.safetensors", "train/train_log.jsonl", "eval/generations.jsonl",
                "eval/summary.json", "baselines/oracle/summary.json", "baselines/expert/summary.json",
                "tables/table1.md", "tables/table2.tex", "tables/table1.csv", "viz/index.html", "viz_baseline/index.html"):
        assert (out / rel).is_file(), rel
    oracle = json.loads((out / "baselines/oracle/summary.json").read_text())
    assert oracle["subsets"]["mixed"]["meta_action_acc"] == 1.0
    n_val = sum(1 for _ in (out / "dataset/val.jsonl").open())
    assert sum(1 for _ in (out / "eval/generations.jsonl").open()) == n_val
