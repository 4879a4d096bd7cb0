"""``ccot eval``: generate with a model and score, or score an existing generations file.

Generate and score::

    ccot eval dataset=DIR split=val adapter=outputs/train/full/adapter out_dir=OUT
    ccot eval dataset=DIR model_path=Qwen/Qwen2.5-VL-7B-Instruct out_dir=OUT     # zero-shot
    ccot eval dataset=DIR model_path=llava-hf/llava-1.5-7b-hf eval/family@family=llava out_dir=OUT
    ccot eval dataset=DIR adapter=outputs/train/full/adapter structured=true out_dir=OUT    # JSON-schema decoding
    ccot eval dataset=DIR model_path=MERGED backend=vllm structured=true out_dir=OUT

Score only (no model is loaded)::

    ccot eval dataset=DIR generations=OUT/generations.jsonl

Writes ``OUT/generations.jsonl`` (resumable), ``OUT/per_sample.jsonl`` (every field, every
metric of every record), ``OUT/summary.json`` (positive / negative / mixed, each key naming its
convention, e.g. ``l2_avg@3s``, ``coll_any@3s``) and prints a compact table.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ccot.config import config_hash, to_container
from ccot.eval.io import load_records, read_generations, write_json, write_jsonl
from ccot.eval.score import score_generations

log = logging.getLogger(__name__)

# (label, summary key, kind) rows of the printed table; kind: pct = rate in %, m = metres, n = count.
SUMMARY_ROWS: tuple[tuple[str, str, str], ...] = (
    ("n", "n", "n"),
    ("parse failure (no JSON)", "parse_failure_rate", "pct"),
    ("schema invalid", "schema_invalid_rate", "pct"),
    ("language acc", "language_acc", "pct"),
    ("  stage 1 scene", "language_acc/stage1_scene", "pct"),
    ("  stage 2 critical object", "language_acc/stage2_critical_object", "pct"),
    ("  stage 3 risk", "language_acc/stage3_risk", "pct"),
    ("  stage 4 counterfactual", "language_acc/stage4_counterfactual", "pct"),
    ("  stage 5 meta-action", "language_acc/stage5_meta_action", "pct"),
    ("risk acc", "risk_acc", "pct"),
    ("risk recall (Unsafe)", "risk_recall", "pct"),
    ("meta-action acc (both)", "meta_action_acc", "pct"),
    ("tree consistency", "tree_consistency", "pct"),
    ("L2 avg@1s", "l2_avg@1s", "m"),
    ("L2 avg@3s", "l2_avg@3s", "m"),
    ("L2 at@1s", "l2_at@1s", "m"),
    ("L2 at@3s", "l2_at@3s", "m"),
    ("coll any@3s", "coll_any@3s", "pct"),
    ("coll step@3s", "coll_step@3s", "pct"),
    ("coll mean@3s", "coll_mean@3s", "pct"),
)


def _fmt(value: Any, kind: str) -> str:
    if value is None:
        return "N/A"
    if kind == "pct":
        return f"{100.0 * float(value):.1f}%"
    if kind == "m":
        return f"{float(value):.2f} m"
    return str(value)


def format_summary(summary: dict[str, Any], title: str | None = None) -> str:
    """A compact text table of a summary: rows = metrics, columns = positive / negative / mixed."""
    subsets = summary["subsets"]
    cols = ("positive", "negative", "mixed")
    lines = []
    if title:
        lines.append(title)
    width = max(len(r[0]) for r in SUMMARY_ROWS)
    lines.append(f"{'metric'.ljust(width)}  " + "  ".join(c.rjust(9) for c in cols))
    for label, key, kind in SUMMARY_ROWS:
        vals = [_fmt(subsets[c].get(key), kind) if subsets[c].get("n") else "-" for c in cols]
        if all(v in ("N/A", "-") for v in vals) and key not in ("language_acc", "risk_acc", "risk_recall"):
            continue
        lines.append(f"{label.ljust(width)}  " + "  ".join(v.rjust(9) for v in vals))
    lines.append("L2 'avg' = mean over waypoints <= T, 'at' = error at T; coll 'any' = any step <= T (the paper's Coll.).")
    lines += summary.get("notes", [])
    return "\n".join(lines)


def metrics_cfg_of(cfg: DictConfig) -> dict[str, Any]:
    """The metrics block of an eval/baselines config, with the run's variant."""
    m = to_container(cfg.metrics) if "metrics" in cfg else {}
    if "variant" in cfg and cfg.variant is not None:
        m["variant"] = str(cfg.variant)
    return m


def score_and_write(records: list[dict[str, Any]], generations: dict[str, str], out_dir: str | Path,
                    mcfg: dict[str, Any], run_info: dict[str, Any] | None = None) -> tuple[list[dict], dict]:
    """Score and write ``per_sample.jsonl`` + ``summary.json`` under ``out_dir``."""
    rows, summary = score_generations(records, generations, mcfg)
    summary["run"] = run_info or {}
    out = Path(out_dir)
    write_jsonl(out / "per_sample.jsonl", rows)
    write_json(out / "summary.json", summary)
    return rows, summary


def structured_switch(cfg: DictConfig) -> bool:
    """``structured`` (both backends; ``vllm.structured`` is its older spelling): a real boolean only."""
    values = [cfg.get("structured", False), cfg.vllm.get("structured", False) if "vllm" in cfg else False]
    for key, value in zip(("structured", "vllm.structured"), values, strict=True):
        if not isinstance(value, bool):
            raise ValueError(f"ccot eval: {key}={value!r}: expected true or false")
    return any(values)


def run(cfg: DictConfig) -> int:
    """Generate with a model (model_path=, adapter=) and score, or score generations=FILE; see module doc."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if cfg.dataset is None or cfg.dataset == "???":
        raise ValueError("ccot eval: set dataset=DIR (a ccot build output) or a records .jsonl file")
    records = load_records(cfg.dataset, cfg.split, cfg.get("limit"))
    mcfg = metrics_cfg_of(cfg)
    if cfg.get("generations"):
        gen_path = Path(cfg.generations)
        if not gen_path.is_file():
            raise FileNotFoundError(f"generations file {gen_path} not found")
        out_dir = Path(cfg.out_dir) if cfg.get("out_dir") else gen_path.parent
        generations = read_generations(gen_path)
        mode = "score-only"
    else:
        if not cfg.get("out_dir"):
            raise ValueError("ccot eval: set out_dir=DIR for the generations and scores")
        out_dir = Path(cfg.out_dir)
        gen_path = out_dir / "generations.jsonl"
        family = to_container(cfg.family)
        structured = structured_switch(cfg)
        common = dict(model=cfg.get("model_path"), adapter=cfg.get("adapter"), variant=str(cfg.variant), family=family,
                      max_new_tokens=int(cfg.max_new_tokens), min_pixels=cfg.get("min_pixels"), max_pixels=cfg.get("max_pixels"))
        if cfg.backend == "hf":
            from ccot.eval.generate import generate_hf

            generations = generate_hf(records, gen_path, batch_size=int(cfg.batch_size), dtype=str(cfg.dtype),
                                      device=str(cfg.device), structured=structured, **common)
        elif cfg.backend == "vllm":
            from ccot.eval.generate import generate_vllm

            v = cfg.vllm
            generations = generate_vllm(records, gen_path, batch_size=int(v.batch_size), structured=structured,
                                        max_model_len=int(v.max_model_len), gpu_memory_utilization=float(v.gpu_memory_utilization),
                                        tensor_parallel_size=int(v.tensor_parallel_size), **common)
        else:
            raise ValueError(f"ccot eval: backend must be 'hf' or 'vllm', got {cfg.backend!r}")
        mode = f"generate ({cfg.backend})"
    run_info = {
        "mode": mode,
        "dataset": str(cfg.dataset),
        "split": str(cfg.split),
        "generations": str(gen_path),
        "model": cfg.get("model_path"),
        "adapter": cfg.get("adapter"),
        "family": cfg.family.get("name") if "family" in cfg else None,
        "backend": cfg.get("backend"),
        "structured": structured_switch(cfg) if not cfg.get("generations") else None,
        "label": cfg.get("label"),
        "config_hash": config_hash(cfg),
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    _, summary = score_and_write(records, generations, out_dir, mcfg, run_info)
    if cfg.get("print_summary", True):
        print(format_summary(summary, f"ccot eval: {len(records)} records, variant {summary['variant']}, {mode} -> {out_dir}"))
    return 0
