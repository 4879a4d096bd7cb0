"""ccot eval: scoring an existing generations file (no model) and the resumable generations file."""

from __future__ import annotations

import json

import pytest

from ccot.config import compose
from ccot.eval.evaluate import format_summary, run
from ccot.eval.io import append_generations, read_generations, read_jsonl
from ccot.labels.prompt import answer_text


def _dataset(tmp_path, records):
    d = tmp_path / "data"
    d.mkdir()
    (d / "val.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return d


def test_score_only_writes_per_sample_and_summary(records, tmp_path, capsys):
    data = _dataset(tmp_path, records)
    gen = tmp_path / "run" / "generations.jsonl"
    append_generations(gen, [{"id": r["id"], "text": answer_text(r, "wo_cot")} for r in records[:3]])
    cfg = compose("eval", [f"dataset={data}", f"generations={gen}", "variant=wo_cot"])
    assert run(cfg) == 0
    rows = read_jsonl(tmp_path / "run" / "per_sample.jsonl")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert len(rows) == 4 and summary["n_missing_generations"] == 1
    assert summary["variant"] == "wo_cot" and summary["run"]["mode"] == "score-only"
    m = summary["subsets"]["mixed"]
    assert m["language_acc"] is None and m["parse_failure_rate"] == 0.25
    assert {"l2_avg@1s", "l2_at@3s", "coll_any@3s", "coll_step@3s", "coll_mean@3s"} <= set(m)
    out = capsys.readouterr().out
    assert "L2 avg@3s" in out and "N/A" in out and "extrapolated at constant velocity" in out


def test_generations_file_resume_and_truncated_last_line(tmp_path):
    path = tmp_path / "g.jsonl"
    append_generations(path, [{"id": "a", "text": "{}"}])
    with path.open("a") as f:
        f.write('{"id": "b", "te')  # interrupted mid-line
    assert read_generations(path) == {"a": "{}"}
    append_generations(path, [{"id": "b", "text": "[]"}])  # the resumed run starts a clean line
    assert read_generations(path) == {"a": "{}", "b": "[]"}
    with path.open("a") as f:
        f.write("garbage\n")
    with pytest.raises(ValueError, match=r"g.jsonl:3: not a JSON object"):
        read_generations(path)


def test_format_summary_marks_na(records):
    from ccot.eval.score import score_generations

    _, s = score_generations(records, {r["id"]: answer_text(r, "full") for r in records})
    text = format_summary(s)
    line = next(ln for ln in text.splitlines() if ln.startswith("risk recall"))
    assert line.split()[-3] == "N/A"  # positive subset: no Unsafe truth


def test_every_eval_config_composes():
    assert compose("eval", ["dataset=x", "model_path=/m", "adapter=/a"]).model_path == "/m"
    for name, overrides in [("eval", ["dataset=x"]), ("baselines", ["dataset=x", "out_dir=y"]), ("tables", []),
                            ("viz", ["dataset=x", "out_dir=y"])]:
        compose(name, overrides)
    for fam in ("qwen", "llava", "llama", "internvl", "deepseek"):
        cfg = compose("eval", ["dataset=x", f"eval/family@family={fam}"])
        assert cfg.family.name == fam and cfg.metrics.variant == "full"
