"""``ccot tables``: the paper's Table 1 (main results) and Table 2 (ablations by validation type).

Input: eval output dirs (each with the ``summary.json`` of ``ccot eval`` / ``ccot baselines``),
listed in ``configs/tables.yaml`` with a label and the table/row they fill. Output under
``out_dir``: ``table1.md``, ``table1.tex``, ``table1.csv``, ``table2.md``, ``table2.tex``,
``table2.csv``. The paper's published rows are printed beside ours and labelled ``paper``; a
footnote states the metric conventions of our numbers. Only reads JSON: no model, no GPU.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from ccot.config import to_container

log = logging.getLogger(__name__)

# Published numbers (paper-ccot.tex Tables 1-2; metrics-and-anchors section 2). None = N/A.
# Columns: language acc %, risk acc %, risk recall %, L2@1s m, L2@3s m, Coll. %.
PAPER_TABLE1: tuple[tuple[str, tuple[float | None, ...]], ...] = (
    ("LLaVA-1.5 (7B)", (63.5, 70.2, 58.1, 0.76, 2.92, 6.84)),
    ("Llama-3.2-Vision (11B)", (69.8, 75.6, 63.7, 0.70, 2.64, 5.91)),
    ("InternVL-2.5 (8B)", (72.4, 76.9, 63.5, 0.63, 2.35, 5.01)),
    ("DeepSeek-VL (7B)", (74.1, 78.8, 69.2, 0.68, 2.55, 5.57)),
    ("Qwen2.5-VL (7B)", (75.6, 82.3, 68.7, 0.66, 2.38, 5.03)),
    ("C-CoT (Ours)", (84.2, 85.8, 81.9, 0.54, 1.98, 3.52)),
)
PAPER_TABLE2: dict[str, dict[str, tuple[float | None, ...]]] = {
    "positive": {
        "wo_cot": (None, None, None, 0.35, 1.85, 2.83),
        "wo_cf": (85.9, 83.8, None, 0.32, 1.61, 1.31),
        "wo_meta": (86.3, 93.4, None, 0.33, 1.73, 1.45),
        "full": (86.5, 93.8, None, 0.32, 1.58, 1.12),
    },
    "negative": {
        "wo_cot": (None, None, None, 0.78, 2.87, 10.39),
        "wo_cf": (83.5, 77.1, 70.8, 1.15, 3.68, 8.92),
        "wo_meta": (82.9, 79.3, 81.5, 0.98, 2.94, 9.13),
        "full": (83.4, 78.2, 81.6, 1.19, 3.72, 8.64),
    },
    "mixed": {
        "wo_cot": (None, None, None, 0.58, 2.35, 4.72),
        "wo_cf": (81.8, 83.5, 78.0, 0.55, 2.03, 3.69),
        "wo_meta": (82.5, 85.0, 81.5, 0.56, 2.14, 3.95),
        "full": (84.2, 85.8, 81.9, 0.54, 1.98, 3.52),
    },
}
VARIANT_LABELS = {
    "wo_cot": "w/o CoT",
    "wo_cf": "w/o Counterfactual Reasoning",
    "wo_meta": "w/o Meta-Action Abstraction",
    "full": "Full Model",
}
SUBSET_LABELS = {"positive": "Positive Samples", "negative": "Negative Samples", "mixed": "Mixed Samples"}
HEADERS = ("Lang. Acc. (%)", "Risk Acc. (%)", "Risk Rec. (%)", "L2@1s (m)", "L2@3s (m)", "Coll. (%)")
KINDS = ("pct", "pct", "pct", "m", "m", "pct2")  # the paper prints Coll. with 2 decimals
EXTRA_HEADERS = ("N", "Parse fail. (%)")


def metric_keys(cfg: dict[str, Any]) -> list[str]:
    """Summary keys of the six columns under the configured conventions."""
    l2 = f"{cfg.get('l2_prefix', 'l2')}_{cfg.get('l2_convention', 'avg')}"
    coll = f"coll_{cfg.get('coll_aggregation', 'any')}@{float(cfg.get('coll_horizon_s', 3.0)):g}s"
    return ["language_acc", "risk_acc", "risk_recall", f"{l2}@1s", f"{l2}@3s", coll]


def _load_summary(run: dict[str, Any]) -> dict[str, Any]:
    path = Path(run["dir"]) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"tables: run {run.get('label', run['dir'])!r} has no {path}; run ccot eval first")
    return json.loads(path.read_text(encoding="utf-8"))


def _cell(value: float | None, kind: str, not_meaningful: bool = False, empty: bool = False) -> str:
    if empty:
        return "-"
    if value is None:
        return "N/A"
    if not_meaningful:
        return "n/m"
    if kind == "pct":
        return f"{100.0 * value:.1f}"
    return f"{100.0 * value:.2f}" if kind == "pct2" else f"{value:.2f}"


def _paper_cell(value: float | None, kind: str) -> str:
    if value is None:
        return "N/A"
    return f"{value:.1f}" if kind == "pct" else f"{value:.2f}"  # pct2 and m: 2 decimals


def our_row(summary: dict[str, Any], subset: str, keys: Sequence[str]) -> tuple[list[str], list[Any]]:
    """Formatted cells and raw values of one summary subset (the six columns, then N and parse failures)."""
    sub = summary["subsets"].get(subset, {"n": 0})
    empty = not sub.get("n")
    bad = set(summary.get("baseline", {}).get("not_meaningful", []))
    cells = [_cell(sub.get(k), kind, k in bad, empty) for k, kind in zip(keys, KINDS, strict=True)]
    raw = [None if empty else sub.get(k) for k in keys]
    cells += [str(sub.get("n", 0)), "-" if empty else _cell(sub.get("parse_failure_rate"), "pct")]
    raw += [sub.get("n", 0), sub.get("parse_failure_rate")]
    return cells, raw


def footnote(cfg: dict[str, Any], summaries: Sequence[dict[str, Any]]) -> list[str]:
    keys = metric_keys(cfg)
    lines = [
        f"Ours: keys {', '.join(keys)} of summary.json. L2@T '{cfg.get('l2_convention', 'avg')}' = "
        + ("mean Euclidean error over the waypoints with time <= T (ST-P3 / VAD / OmniDrive)" if cfg.get("l2_convention", "avg") == "avg"
           else "error of the waypoint at exactly T (UniAD)")
        + f", against the {'recorded (expert) future' if cfg.get('l2_prefix') == 'l2_expert' else 'target trajectory' if cfg.get('l2_prefix') == 'l2_target' else 'l2_reference trajectory of the eval run'}.",
        f"Coll. = coll_{cfg.get('coll_aggregation', 'any')}@{float(cfg.get('coll_horizon_s', 3.0)):g}s: oriented ego box at each predicted "
        "waypoint vs the other vehicles' boxes at the same time; 'any' = the sample collides at any waypoint <= T. "
        "Actors past a recording's end are extrapolated at constant velocity.",
        "Unparseable outputs count as wrong in every metric (never dropped); 'Parse fail.' is the share without a JSON object. "
        "Risk recall: Unsafe is positive; N/A when a subset has no Unsafe truth. Language Acc. is N/A for w/o CoT (no reasoning stages).",
        "n/m: copied from the labels by a model-free baseline (only the oracle's language/risk columns are meaningful).",
        "paper: published numbers of the C-CoT paper (DeepAccident-CCoT validation set, 2,496 windows); its metric "
        "conventions are not stated beyond 'average L2' and 'collision rate', so they are beside ours, not comparable row for row.",
    ]
    datasets = sorted({str(s.get("run", {}).get("dataset")) for s in summaries if s.get("run", {}).get("dataset")})
    if datasets:
        lines.append("Ours evaluated on: " + ", ".join(datasets) + ".")
    return lines


def _md(header: Sequence[str], rows: Sequence[Sequence[str]], title: str, notes: Sequence[str], n_left: int) -> str:
    out = [f"**{title}**", "", "| " + " | ".join(header) + " |",
           "|" + "---|" * n_left + "---:|" * (len(header) - n_left)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    out.append("")
    out += [f"{k + 1}. {n}" for k, n in enumerate(notes)]
    return "\n".join(out) + "\n"


def _tex_escape(text: str) -> str:
    return (text.replace("\\", r"\textbackslash{}").replace("&", r"\&").replace("%", r"\%").replace("_", r"\_")
            .replace("#", r"\#"))


def _tex_head(left: Sequence[str]) -> list[str]:
    n = len(left)
    c = n + 1
    return [
        r"\toprule",
        " & " * (n - 1) + r" & \multicolumn{1}{c}{Language} & \multicolumn{2}{c}{Risk Prediction} & "
        r"\multicolumn{3}{c}{Output Trajectory} & \multicolumn{2}{c}{} \\",
        rf"\cmidrule(lr){{{c}-{c}}} \cmidrule(lr){{{c + 1}-{c + 2}}} \cmidrule(lr){{{c + 3}-{c + 5}}}",
        " & ".join(left) + r" & Acc. & Acc. & Rec. & L2@1s & L2@3s & Coll. & N & Parse fail. \\",
        " & " * (n - 1) + r" & (\%)$\uparrow$ & (\%)$\uparrow$ & (\%)$\uparrow$ & (m)$\downarrow$ & (m)$\downarrow$ "
        r"& (\%)$\downarrow$ & & (\%) \\",
        r"\midrule",
    ]


def _tex_wrap(body: list[str], n_left: int, caption: str, label: str, notes: Sequence[str]) -> str:
    cols = "l" * n_left + "c" * 8
    out = [r"% Generated by ccot tables; needs \usepackage{booktabs,multirow}", r"\begin{table*}[t]", r"\centering",
           rf"\caption{{{_tex_escape(caption)}}}", rf"\label{{{label}}}", r"\scriptsize", rf"\begin{{tabular}}{{{cols}}}"]
    out += body + [r"\bottomrule", r"\end{tabular}"]
    out += [r"\par\smallskip\parbox{\textwidth}{\tiny " + " ".join(f"({k + 1}) {_tex_escape(n)}" for k, n in enumerate(notes)) + "}"]
    out += [r"\end{table*}"]
    return "\n".join(out) + "\n"


def _csv(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if v is None else (round(v, 6) if isinstance(v, float) else v) for v in r])
    return buf.getvalue()


def build_table1(runs: Sequence[dict[str, Any]], cfg: dict[str, Any]) -> dict[str, str]:
    """Table 1 (one subset, default mixed): published rows, then ours."""
    keys = metric_keys(cfg)
    subset = cfg.get("table1_subset", "mixed")
    runs1 = [r for r in runs if 1 in r.get("tables", [1])]
    summaries = [_load_summary(r) for r in runs1]
    header = ["Method", "Source", *HEADERS, *EXTRA_HEADERS]
    md_rows, tex_rows, csv_rows = [], [], []
    if cfg.get("published", True):
        for name, vals in PAPER_TABLE1:
            cells = [_paper_cell(v, k) for v, k in zip(vals, KINDS, strict=True)] + ["", ""]
            md_rows.append([name, "paper", *cells])
            tex_rows.append(" & ".join([_tex_escape(name), r"\textit{paper}", *cells]) + r" \\")
            csv_rows.append(["table1", subset, name, "paper", *vals, None, None])
        tex_rows.append(r"\midrule")
    for run, s in zip(runs1, summaries, strict=True):
        label = run.get("label") or s.get("run", {}).get("label") or Path(run["dir"]).name
        cells, raw = our_row(s, subset, keys)
        md_rows.append([label, "ours", *cells])
        tex_rows.append(" & ".join([_tex_escape(label), "ours", *(_tex_escape(c) for c in cells)]) + r" \\")
        csv_rows.append(["table1", subset, label, "ours", *raw])
    notes = footnote(cfg, summaries)
    title = f"Table 1: quantitative comparison ({subset} samples)"
    return {
        "md": _md(header, md_rows, title, notes, 2),
        "tex": _tex_wrap(_tex_head(["Method", "Source"]) + tex_rows, 2, title, "tab:main_results_ccot", notes),
        "csv": _csv(["table", "subset", "method", "source", *keys, "n", "parse_failure_rate"], csv_rows),
    }


def build_table2(runs: Sequence[dict[str, Any]], cfg: dict[str, Any]) -> dict[str, str]:
    """Table 2: for each validation type, the variants (paper rows beside ours)."""
    keys = metric_keys(cfg)
    runs2 = [r for r in runs if 2 in r.get("tables", [1])]
    summaries = [_load_summary(r) for r in runs2]
    header = ["Validation Type", "Model Variant", "Source", *HEADERS, *EXTRA_HEADERS]
    md_rows, tex_rows, csv_rows = [], [], []
    order = list(VARIANT_LABELS)
    for gi, subset in enumerate(cfg.get("table2_subsets", ["positive", "negative", "mixed"])):
        group: list[tuple[str, str, list[str], list[Any]]] = []
        for variant in order:
            if cfg.get("published", True):
                vals = PAPER_TABLE2[subset][variant]
                group.append((VARIANT_LABELS[variant], "paper", [_paper_cell(v, k) for v, k in zip(vals, KINDS, strict=True)] + ["", ""],
                              [*vals, None, None]))
            for run, s in zip(runs2, summaries, strict=True):
                if (run.get("variant") or s.get("variant")) != variant:
                    continue
                cells, raw = our_row(s, subset, keys)
                label = run.get("label") or VARIANT_LABELS[variant]
                group.append((label, "ours", cells, raw))
        if gi:
            tex_rows.append(r"\midrule")
        for k, (label, source, cells, raw) in enumerate(group):
            first = SUBSET_LABELS[subset] if k == 0 else ""
            md_rows.append([first, label, source, *cells])
            lead = rf"\multirow{{{len(group)}}}{{*}}{{{SUBSET_LABELS[subset]}}}" if k == 0 else ""
            src = r"\textit{paper}" if source == "paper" else "ours"
            tex_rows.append(" & ".join([lead, _tex_escape(label), src, *(_tex_escape(c) for c in cells)]) + r" \\")
            csv_rows.append(["table2", subset, label, source, *raw])
    notes = footnote(cfg, summaries)
    notes.insert(2, "Negative samples: the paper's ground truth is the recorded crash path, so a larger L2 can mean a safer "
                    "deviation; use l2_prefix=l2_expert for that reading, l2_target for the labeller's safe target.")
    title = "Table 2: ablations under different validation settings"
    return {
        "md": _md(header, md_rows, title, notes, 3),
        "tex": _tex_wrap(_tex_head(["Validation Type", "Model Variant", "Source"]) + tex_rows, 3, title, "tab:ablation_ccot", notes),
        "csv": _csv(["table", "subset", "variant", "source", *keys, "n", "parse_failure_rate"], csv_rows),
    }


def build_tables(runs: Sequence[dict[str, Any]], cfg: dict[str, Any], out_dir: str | Path | None = None) -> dict[str, dict[str, str]]:
    """Both tables in Markdown, LaTeX and CSV; written to ``out_dir`` when given."""
    out = {"table1": build_table1(runs, cfg), "table2": build_table2(runs, cfg)}
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        for name, formats in out.items():
            for ext, text in formats.items():
                (d / f"{name}.{ext}").write_text(text, encoding="utf-8")
    return out


def run(cfg: DictConfig) -> int:
    """Build Table 1 and Table 2 from eval output dirs (runs=[{dir, label, tables, variant}], out_dir=OUT)."""
    c = to_container(cfg)
    runs = c.get("runs") or []
    for r in runs:
        if "dir" not in r:
            raise ValueError(f"tables: every run needs a 'dir' (an eval output folder), got {r}")
        r["tables"] = [int(t) for t in r.get("tables", [1])]
    out = build_tables(runs, c, c["out_dir"])
    print(out["table1"]["md"])
    print(out["table2"]["md"])
    print(f"tables written to {c['out_dir']}/table{{1,2}}.{{md,tex,csv}}")
    return 0
