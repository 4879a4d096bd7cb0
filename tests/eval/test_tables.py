"""Tables from fixture eval outputs match the stored expected Markdown; LaTeX and CSV are consistent."""

from __future__ import annotations

import csv
import io
import os

import pytest

from ccot.config import compose, to_container
from ccot.eval.tables import PAPER_TABLE1, build_tables, run

RUNS = [
    {"dir": "qwen_zeroshot", "label": "Qwen2.5-VL (7B), zero-shot", "tables": [1]},
    {"dir": "expert", "label": "Expert (baseline)", "tables": [1]},
    {"dir": "full", "label": "C-CoT (ours)", "tables": [1, 2], "variant": "full"},
    {"dir": "wo_cot", "tables": [2], "variant": "wo_cot"},
    {"dir": "wo_cf", "tables": [2], "variant": "wo_cf"},
    {"dir": "wo_meta", "tables": [2], "variant": "wo_meta"},
]


def _build(fixtures_dir, **over):
    cfg = to_container(compose("tables", []))
    cfg.update(over)
    runs = [{**r, "dir": str(fixtures_dir / "tables" / r["dir"])} for r in RUNS]
    return build_tables(runs, cfg)


def test_tables_match_the_stored_markdown(fixtures_dir):
    out = _build(fixtures_dir)
    got = out["table1"]["md"] + "\n" + out["table2"]["md"]
    expected_path = fixtures_dir / "tables" / "expected.md"
    if os.environ.get("CCOT_UPDATE_GOLDEN"):
        expected_path.write_text(got)
    assert got == expected_path.read_text()


def test_published_rows_and_conventions_are_labelled(fixtures_dir):
    out = _build(fixtures_dir)
    md1 = out["table1"]["md"]
    for name, vals in PAPER_TABLE1:
        assert f"| {name} | paper | {vals[0]:.1f} |" in md1
    assert "| C-CoT (ours) | ours | 88.7 | 90.0 | 66.7 | 0.51 | 2.06 | 10.00 | 10 | 0.0 |" in md1
    assert "| Expert (baseline) | ours | n/m | n/m | n/m | 0.08 |" in md1
    assert "l2_avg@1s" in md1 and "coll_any@3s" in md1
    md2 = out["table2"]["md"]
    assert "| Positive Samples | w/o CoT | paper | N/A | N/A | N/A | 0.35 | 1.85 | 2.83 |" in md2
    assert "| w/o CoT | ours | N/A | N/A | N/A | 0.40 |" in md2  # ours: N/A where the variant has no language
    assert md2.count("| ours |") == 12  # 4 variants x 3 validation types


def test_latex_is_booktabs_and_csv_holds_raw_values(fixtures_dir):
    out = _build(fixtures_dir)
    tex = out["table2"]["tex"]
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex and r"\multirow{8}{*}{Positive Samples}" in tex
    assert "w/o Counterfactual Reasoning" in tex and r"\textit{paper}" in tex
    rows = list(csv.DictReader(io.StringIO(out["table1"]["csv"])))
    ours = next(r for r in rows if r["method"] == "C-CoT (ours)")
    assert float(ours["l2_avg@3s"]) == pytest.approx(2.06) and ours["source"] == "ours"
    assert float(next(r for r in rows if r["source"] == "paper")["coll_any@3s"]) == pytest.approx(6.84)


def test_other_conventions_switch_the_keys(fixtures_dir):
    md = _build(fixtures_dir, l2_convention="at", coll_aggregation="mean", published=False)["table1"]["md"]
    assert "| paper |" not in md and "l2_at@1s" in md and "coll_mean@3s" in md
    assert "| C-CoT (ours) | ours | 88.7 | 90.0 | 66.7 | 0.66 | 3.09 | 3.33 |" in md


def test_run_writes_all_formats(fixtures_dir, tmp_path):
    runs = "[" + ",".join(f"{{dir: {fixtures_dir / 'tables' / r['dir']}, tables: {r['tables']}"
                          + (f", variant: {r['variant']}" if "variant" in r else "") + "}" for r in RUNS) + "]"
    cfg = compose("tables", [f"out_dir={tmp_path}", f"runs={runs}"])
    assert run(cfg) == 0
    for t in ("table1", "table2"):
        for ext in ("md", "tex", "csv"):
            assert (tmp_path / f"{t}.{ext}").stat().st_size > 0


def test_missing_run_dir_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="run ccot eval first"):
        build_tables([{"dir": str(tmp_path / "nope"), "tables": [1]}], {})
