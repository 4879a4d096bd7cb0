"""``ccot tables``: the paper's Table 1 (main results), Table 2 (ablations by validation type) and
Table 3 (reasoning-plan consistency of every run, baselines included).

Input: eval output dirs (each with the ``summary.json`` of ``ccot eval`` / ``ccot baselines``,
and the ``scene_stats.json`` beside it), listed in ``configs/tables.yaml`` with a label and the
table/row they fill. A run's ``dir`` may list several folders: runs of one config with different
seeds, shown as mean +- std across seeds. Output under ``out_dir``: ``table{1,2,3}.{md,tex,csv}``.

- Every number of ours carries its 95 % bootstrap interval (scenarios resampled; for several seeds
  the same scenario resample is applied to every seed and the seed mean taken).
- The protocol card of the runs is printed under each table; runs whose cards differ (another
  metric config, another dataset or split) are refused unless ``allow_mixed_protocols=true``.
- Table 1 must hold a blind baseline row (an ego-status-only planner: ``ccot baselines``'
  ego_mlp, constant_velocity, constant_acceleration) unless ``require_blind_baselines=false``.
- The paper's published rows are printed beside ours and labelled ``paper``.

Readers trust nothing: a metric that is not a finite number (NaN, Infinity, a string) is refused
naming the file and key; a run listed twice, or two rows with one label, is refused; ``runs=[]``
is refused under ``require_blind_baselines`` and warned about otherwise. The tables are written
through :func:`ccot.outputs.stage_output`: all of them or none, published together, so a failed or
killed run leaves the previous tables whole; a rerun replaces the tables it wrote before (never
another file: anything else in the folder is kept, and a folder of other files needs
``overwrite=true``).

Only reads JSON: no model, no GPU.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from ccot.config import ConfigError
from ccot.config_models import TablesConfig
from ccot.jsonl import non_finite_key, read_json_file
from ccot.scoring.protocol import card_line, comparable_key
from ccot.tables.files import table_output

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
SAFETY_HEADERS = ("Mitig. (0-5)", "PDMS w/o DAC")
SAFETY_KEYS = ("mitigation", "pdm_score_no_dac")
EXTRA_HEADERS = ("N", "Parse fail. (%)")


def _headline(cfg: dict[str, Any], cards: Sequence[dict[str, Any] | None]) -> tuple[str, str]:
    """The L2 convention and collision aggregation: the config's, else the runs' protocol headline."""
    head = next((c.get("l2", {}).get("headline") for c in cards if c), None) or "l2_avg, coll_any"
    l2_default, coll_default = (h.strip().split("_", 1)[1] for h in head.split(","))
    return cfg.get("l2_convention") or l2_default, cfg.get("coll_aggregation") or coll_default


def metric_keys(cfg: dict[str, Any], cards: Sequence[dict[str, Any] | None] = ()) -> list[str]:
    """Summary keys of the six columns under the configured conventions."""
    conv, agg = _headline(cfg, cards)
    l2 = f"{cfg.get('l2_prefix', 'l2')}_{conv}"
    coll = f"coll_{agg}@{float(cfg.get('coll_horizon_s', 3.0)):g}s"
    return ["language_acc", "risk_acc", "risk_recall", f"{l2}@1s", f"{l2}@3s", coll]


def _run_dirs(run: dict[str, Any]) -> list[Path]:
    d = run["dir"]
    return [Path(x) for x in (d if isinstance(d, (list, tuple)) else [d])]


def read_finite_json(path: Path, what: str) -> Any:
    """A JSON file of ccot's that must hold finite numbers only (ccot writes NaN as null).

    Raises:
        ConfigError: a NaN or Infinity in it (the file and the key named).
    """
    value = read_json_file(path, what)
    bad = non_finite_key(value)
    if bad is not None:
        raise ConfigError(f"tables: {path}: {bad} is not a finite number (NaN or Infinity); a {what} holds finite "
                          "numbers or null: was the file edited, or written by another tool?")
    return value


def _load_summary(path_dir: Path, label: str) -> dict[str, Any]:
    path = path_dir / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"tables: run {label!r} has no {path}; run ccot eval first")
    summary = read_finite_json(path, "ccot eval summary")
    if not isinstance(summary, dict) or not isinstance(summary.get("subsets"), dict):
        raise ConfigError(f"tables: {path}: expected a ccot eval summary (an object with 'subsets'), got "
                          f"{str(summary)[:100]!r}")
    return summary


def _load_stats(path_dir: Path) -> dict[str, Any] | None:
    path = path_dir / "scene_stats.json"
    if not path.is_file():
        return None
    stats = read_finite_json(path, "ccot eval scene_stats")
    for subset, st in (stats.items() if isinstance(stats, dict) else [("(top level)", stats)]):
        try:
            shapes = {np.asarray(st["num"], dtype=np.float64).shape, np.asarray(st["den"], dtype=np.float64).shape}
            ok = len(shapes) == 1 and len(st["scenes"]) == next(iter(shapes))[0]
        except (KeyError, TypeError, ValueError, IndexError):
            ok = False
        if not ok:
            raise ConfigError(f"tables: {path}: {subset} is not a ccot scene_stats block (scenes, keys and numeric "
                              "num / den tables of one length)")
    return stats


def _number(value: Any, where: Path | None, key: str, subset: str) -> float | None:
    """A metric value as a float (None for null); anything but a finite number is refused naming the file and key."""
    if value is None:
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value):
        return float(value)
    raise ConfigError(f"tables: {where or 'a summary'}: {key} of subset {subset} is {value!r}; expected a finite number "
                      "(or null)")


def _interval(value: Any, where: Path | None, key: str, subset: str) -> list[float] | None:
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f"tables: {where or 'a summary'}: ci95.{key} of subset {subset} is {value!r}; expected "
                          "[low, high]")
    return [_number(v, where, f"ci95.{key}", subset) for v in value]


class RunCell:
    """One run (one or several seeds) in one subset: value, interval, spread."""

    def __init__(self, summaries: list[dict[str, Any]], stats: list[dict[str, Any] | None], subset: str,
                 keys: Sequence[str], sources: Sequence[Path] | None = None):
        where = list(sources) if sources is not None else [None] * len(summaries)
        self.subs = [s["subsets"].get(subset, {"n": 0}) for s in summaries]
        for sub, path in zip(self.subs, where, strict=True):
            if not isinstance(sub, dict):
                raise ConfigError(f"tables: {path or 'a summary'}: subsets.{subset} is {str(sub)[:80]!r}; expected an object")
        n = self.subs[0].get("n", 0)
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(f"tables: {where[0] or 'a summary'}: n of subset {subset} is {n!r}; expected a count")
        self.n = n
        self.keys = list(keys)
        self.values: dict[str, float | None] = {}
        self.std: dict[str, float | None] = {}
        self.ci: dict[str, list[float] | None] = {}
        seeds = len(summaries)
        for k in keys:
            vals = [_number(s.get(k), path, k, subset) for s, path in zip(self.subs, where, strict=True)]
            if any(v is None for v in vals) or not self.n:
                self.values[k], self.std[k], self.ci[k] = None, None, None
                continue
            self.values[k] = float(np.mean(vals))
            self.std[k] = float(np.std(vals, ddof=1)) if seeds > 1 else None
            self.ci[k] = (_interval((self.subs[0].get("ci95") or {}).get(k), where[0], k, subset) if seeds == 1
                          else _pooled_ci(stats, subset, k, summaries))


def _pooled_ci(stats: list[dict[str, Any] | None], subset: str, key: str, summaries) -> list[float] | None:
    """Interval of the seed mean: one scenario resample applied to every seed, the seeds' ratios averaged."""
    if any(s is None or subset not in s or key not in s[subset]["keys"] for s in stats):
        return None
    card = summaries[0].get("protocol") or {}
    boot = card.get("bootstrap") or {"samples": 1000, "level": 0.95, "seed": 0}
    if not boot.get("samples"):
        return None
    scenes = sorted(set().union(*(s[subset]["scenes"] for s in stats)))
    index = {n: i for i, n in enumerate(scenes)}
    g = len(scenes)
    rng = np.random.default_rng(int(boot.get("seed", 0)))
    draws = rng.integers(0, g, size=(int(boot["samples"]), g)) + (np.arange(int(boot["samples"])) * g)[:, None]
    counts = np.bincount(draws.ravel(), minlength=int(boot["samples"]) * g).reshape(-1, g).astype(np.float64)
    ratios = []
    for s in stats:
        st = s[subset]
        j = st["keys"].index(key)
        num, den = np.zeros(g), np.zeros(g)
        idx = [index[n] for n in st["scenes"]]
        num[idx] = np.asarray(st["num"], dtype=np.float64)[:, j]
        den[idx] = np.asarray(st["den"], dtype=np.float64)[:, j]
        nb, db = counts @ num, counts @ den
        with np.errstate(invalid="ignore", divide="ignore"):
            ratios.append(np.where(db > 0, nb / np.where(db > 0, db, 1.0), np.nan))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a resample without the key's samples: NaN, dropped
        mean = np.nanmean(np.stack(ratios), axis=0)
    alpha = (1.0 - float(boot.get("level", 0.95))) / 2
    if not np.isfinite(mean).any():
        return None
    return [float(np.nanquantile(mean, alpha)), float(np.nanquantile(mean, 1 - alpha))]


def _num(value: float, kind: str) -> str:
    if kind == "pct":
        return f"{100.0 * value:.1f}"
    if kind == "pct2":
        return f"{100.0 * value:.2f}"
    return f"{value:.2f}"


def _cell(rc: RunCell, key: str, kind: str, not_meaningful: bool, intervals: bool) -> str:
    if not rc.n:
        return "-"
    v = rc.values.get(key)
    if v is None:
        return "N/A"
    if not_meaningful:
        return "n/m"
    out = _num(v, kind)
    if rc.std.get(key) is not None:
        out += f" ± {_num(rc.std[key], kind)}"
    ci = rc.ci.get(key)
    if intervals and ci:
        out += f" [{_num(ci[0], kind)}, {_num(ci[1], kind)}]"
    return out


def _paper_cell(value: float | None, kind: str) -> str:
    if value is None:
        return "N/A"
    return f"{value:.1f}" if kind == "pct" else f"{value:.2f}"  # pct2 and m: 2 decimals


class LoadedRun:
    def __init__(self, run: dict[str, Any]):
        self.run = run
        self.dirs = _run_dirs(run)
        label = run.get("label") or self.dirs[0].name
        self.summaries = [_load_summary(d, label) for d in self.dirs]
        self.sources = [d / "summary.json" for d in self.dirs]
        self.stats = [_load_stats(d) for d in self.dirs]
        self.summary = self.summaries[0]
        self.label = run.get("label") or self.summary.get("run", {}).get("label") or self.dirs[0].name
        self.card = self.summary.get("protocol")
        self.not_meaningful = set(self.summary.get("baseline", {}).get("not_meaningful", []))
        self.blind = bool(self.summary.get("baseline", {}).get("blind"))
        keys = {comparable_key(s.get("protocol")) for s in self.summaries}
        if len(keys) > 1:
            raise ConfigError(f"tables: the seeds of run {self.label!r} ({', '.join(map(str, self.dirs))}) have different "
                              "protocol cards; they are not runs of one config")

    def seeds(self) -> list[int]:
        return sorted({int(x) for s in self.summaries for x in (s.get("protocol") or {}).get("seeds", [])})


def check_runs(runs: Sequence[dict[str, Any]]) -> None:
    """Each run is listed once: two entries with the same folders are refused (one row each, never twice).

    Raises:
        ConfigError: naming both entries.
    """
    first: dict[tuple[str, ...], int] = {}
    for i, run in enumerate(runs):
        key = tuple(str(d.expanduser().resolve()) for d in _run_dirs(run))
        if key in first:
            j = first[key]
            raise ConfigError(f"tables: runs[{j}] and runs[{i}] are the same run ({', '.join(key)}; labels "
                              f"{runs[j].get('label')!r} and {run.get('label')!r}): its row would appear twice. List it "
                              "once (tables: [1, 2] puts one run in both tables)")
        first[key] = i


def check_labels(labels: Sequence[str], table: str) -> None:
    """No two of our rows in one table (or one Table 2 subset) share a label: they could not be told apart."""
    seen: set[str] = set()
    for label in labels:
        if label in seen:
            raise ConfigError(f"tables: two rows of {table} are labelled {label!r}; give each run its own label= "
                              "(or list a run of several seeds once, with dir: [seed folders])")
        seen.add(label)


def _seeds_text(r: LoadedRun) -> str:
    if r.seeds():
        return f"{r.label} {r.seeds()}"
    if r.summary.get("baseline"):
        return f"{r.label} none (a deterministic baseline)"
    return f"{r.label} not recorded (pass seed= to ccot eval, or evaluate a training run's folder)"


def check_protocols(runs: Sequence[LoadedRun], allow_mixed: bool, table: str, experiment: str | None = None) -> list[str]:
    """Footnote lines stating the protocol card(s) and every run's seeds; refuses differing cards unless ``allow_mixed``.

    Args:
        experiment: the tables' comparison (``experiment=paper``), whose own note names it: a card's
            sentence naming the same experiment is left out of its line, not repeated.

    Raises:
        ConfigError: runs of one table carry different protocol cards.
    """
    groups: dict[str, list[LoadedRun]] = {}
    for r in runs:
        groups.setdefault(comparable_key(r.card), []).append(r)
    if len(groups) > 1 and not allow_mixed:
        desc = "; ".join(f"{', '.join(r.label for r in rs)}: {json.loads(k) if k != 'none' else 'no card'}"
                         for k, rs in groups.items())
        raise ConfigError(f"tables: {table} would mix runs with different protocol cards ({desc}). Score them under one "
                          "metric config on one dataset split, or pass allow_mixed_protocols=true to print them anyway")
    lines = []
    for rs in groups.values():
        prefix = f"[{', '.join(r.label for r in rs)}] " if len(groups) > 1 else ""
        card = dict(rs[0].card or {})
        card.pop("seeds", None)  # seeds differ per run: listed below
        if experiment is not None and (card.get("experiment") or {}).get("name") == experiment:
            card.pop("experiment")  # the comparison's note says it
        lines.append(prefix + card_line(card or None))
    if runs:
        lines.append("Seeds: " + "; ".join(_seeds_text(r) for r in runs) + ".")
    return lines


def _experiment_name(cfg: dict[str, Any]) -> str | None:
    from ccot.experiment import comparison_of

    c = comparison_of(cfg)
    return None if c is None else c.name


def label_stats_note(runs: Sequence[LoadedRun]) -> list[str]:
    """What the runs' dataset labels teach (the protocol card's ``dataset.label_stats``, from the build's
    manifest), one line per dataset; docs/labels.md says what a model trained on them learns."""
    seen: dict[tuple, list[str]] = {}
    for r in runs:
        ds = (r.card or {}).get("dataset") or {}
        st = ds.get("label_stats")
        if not st:
            continue
        key = (ds.get("labeller"), ds.get("manifest_hash"), json.dumps(st, sort_keys=True))
        seen.setdefault(key, []).append(r.label)
    out = []
    for (labeller, _, st_json), labels in seen.items():
        st = json.loads(st_json)
        safe = st.get("accident_windows_with_safe_leaf")
        share = st.get("leaf_unsafe_share")
        prefix = f"[{', '.join(labels)}] " if len(seen) > 1 else ""
        out.append(prefix + f"Labels of the dataset (labeller={labeller}, all splits, {st.get('windows')} windows): "
                   f"accident windows with a Safe leaf {'N/A' if safe is None else f'{100 * safe:.1f} %'}; targets that "
                   f"are an Unsafe leaf (leaf_unsafe, no Safe leaf to take) {st['leaf_unsafe_targets']}"
                   + ("" if share is None else f" ({100 * share:.1f} %)") + ". A model trained on this build learns "
                   "these counterfactual outcomes and these fallback targets (docs/labels.md, 'What the labels teach').")
    return out


def footnote(cfg: dict[str, Any], runs: Sequence[LoadedRun], keys: Sequence[str], protocol_lines: Sequence[str]) -> list[str]:
    conv, agg = keys[3].split("_")[-1].split("@")[0], keys[5].split("_")[1].split("@")[0]
    l2_text = ("mean Euclidean error over the waypoints with time <= T (ST-P3 / VAD / OmniDrive)" if conv == "avg"
               else "error of the waypoint at exactly T (UniAD)")
    ref = ("recorded (expert) future" if cfg.get("l2_prefix") == "l2_expert" else "target trajectory"
           if cfg.get("l2_prefix") == "l2_target" else "l2_reference trajectory of the eval run")
    agg_text = {"any": "the sample collides at any waypoint <= T", "step": "collision at the waypoint at T (UniAD)",
                "mean": "mean over the waypoints <= T of the collision indicator (VAD / ST-P3)"}[agg]
    lines = [
        f"Ours: keys {', '.join(keys)} of summary.json. L2@T '{conv}' = {l2_text}, against the {ref}.",
        f"Coll. = {keys[5]}: ego box at each predicted waypoint vs the other actors' boxes at the same time; '{agg}' = "
        f"{agg_text}. Actors past a recording's end are extrapolated at constant velocity.",
        "Mitig. = NeuroNCAP-style mitigation score (0-5) on accident windows where keeping speed makes contact; PDMS w/o "
        "DAC = PDM-style score without the drivable-area term (no map): NC x (5 TTC + 5 EP + 2 C) / 12; both through the "
        "labeller's 0.1 s contact test with reacting followers, whose rollouts every record carries whichever labeller "
        "judged its leaves (labeller 2.3 on); N/A: no such accident window, or records built before.",
        "'Parse fail.' = the share of answers without a JSON object (how unparseable answers are scored: the protocol note). "
        "Risk recall: Unsafe is positive; N/A when a subset has no Unsafe truth. Language Acc. is N/A for w/o CoT (no reasoning stages).",
        "[a, b]: 95 % bootstrap interval, scenarios resampled; x ± s: mean ± std across seeds.",
        "n/m: copied from the labels by a model-free baseline (only the oracle's language/risk columns are meaningful); "
        "blind baselines see only the ego's history and speed.",
        "paper: published numbers of the C-CoT paper on its DeepAccident-CCoT validation set: the scene-level 20 % of its "
        "2,496 windows (80/20 split by scene, about 500 windows; the paper gives no exact count), not all 2,496. Other data "
        "and metric conventions the paper does not state beyond 'average L2' and 'collision rate': its rows stand beside "
        "ours for reference and are not comparable row for row, under any experiment.",
    ]
    from ccot.experiment import table_notes

    lines += table_notes(cfg, {r.label: r.card for r in runs})
    lines += label_stats_note(runs)
    lines += list(protocol_lines)
    return lines


def paper_table2_mixture_note() -> str:
    """The paper's own Table 2 does not add up: a mixed value is the window-weighted mean of the positive and
    negative ones, so each column implies a share of negative windows; computed from :data:`PAPER_TABLE2`,
    checked against paper-ccot.tex as printed."""
    implied, outside = {}, []
    for variant, label in VARIANT_LABELS.items():
        for j, head in enumerate(HEADERS):
            pos, neg, mix = (PAPER_TABLE2[sub][variant][j] for sub in ("positive", "negative", "mixed"))
            if j == 2 or None in (pos, neg, mix) or pos == neg:  # recall: over Unsafe windows only, none positive
                continue
            share = (mix - pos) / (neg - pos)
            if variant == "full":
                implied[head.split(" (")[0]] = share
            if not 0.0 <= share <= 1.0:
                outside.append(f"{label} {head.split(' (')[0]} {mix:g} vs {pos:g} / {neg:g}")
    lo, hi = min(implied, key=implied.get), max(implied, key=implied.get)
    return ("The paper's own Table 2 is inconsistent (transcribed here as printed): a mixed value is the window-weighted "
            "mean of the positive and negative ones, so each column implies a share of negative windows; for the Full "
            f"Model it is {100 * implied[lo]:.0f} % ({lo}) to {100 * implied[hi]:.0f} % ({hi}) depending on the column, "
            "against the 38 % (948 of 2,496) the paper states"
            + (f"; {len(outside)} mixed values lie outside their positive-negative range, which no mixture gives ("
               + "; ".join(outside) + ")" if outside else "")
            + ". The inconsistency is the paper's; our rows are scored on one set of windows and add up.")


def _scenario_note(runs: Sequence[LoadedRun], subsets: Sequence[str]) -> list[str]:
    """How many scenarios the intervals resample; a warning where one scenario makes them degenerate."""
    counts = sorted({int(s["subsets"].get(sub, {}).get("n_scenarios", 0)) for r in runs for s in r.summaries
                     for sub in subsets if s["subsets"].get(sub, {}).get("n")})
    if not counts:
        return []
    line = f"Intervals resample {counts[0]}" + (f"-{counts[-1]}" if counts[-1] != counts[0] else "") + " scenarios per row"
    if counts[0] < 2:
        line += "; with a single scenario an interval is degenerate ([x, x]): evaluate on more scenarios"
    return [line + "."]


def _md(header: Sequence[str], rows: Sequence[Sequence[str]], title: str, notes: Sequence[str], n_left: int) -> str:
    out = [f"**{title}**", "", "| " + " | ".join(header) + " |",
           "|" + "---|" * n_left + "---:|" * (len(header) - n_left)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    out.append("")
    out += [f"{k + 1}. {n}" for k, n in enumerate(notes)]
    return "\n".join(out) + "\n"


def _tex_escape(text: str) -> str:
    return (text.replace("\\", r"\textbackslash{}").replace("&", r"\&").replace("%", r"\%").replace("_", r"\_")
            .replace("#", r"\#").replace("±", r"$\pm$"))


def _tex_head(left: Sequence[str]) -> list[str]:
    n = len(left)
    c = n + 1
    return [
        r"\toprule",
        " & " * (n - 1) + r" & \multicolumn{1}{c}{Language} & \multicolumn{2}{c}{Risk Prediction} & "
        r"\multicolumn{3}{c}{Output Trajectory} & \multicolumn{2}{c}{Safety} & \multicolumn{2}{c}{} \\",
        rf"\cmidrule(lr){{{c}-{c}}} \cmidrule(lr){{{c + 1}-{c + 2}}} \cmidrule(lr){{{c + 3}-{c + 5}}} "
        rf"\cmidrule(lr){{{c + 6}-{c + 7}}}",
        " & ".join(left) + r" & Acc. & Acc. & Rec. & L2@1s & L2@3s & Coll. & Mitig. & PDMS & N & Parse fail. \\",
        " & " * (n - 1) + r" & (\%)$\uparrow$ & (\%)$\uparrow$ & (\%)$\uparrow$ & (m)$\downarrow$ & (m)$\downarrow$ "
        r"& (\%)$\downarrow$ & $\uparrow$ & $\uparrow$ & & (\%) \\",
        r"\midrule",
    ]


def _tex_wrap(body: list[str], n_left: int, caption: str, label: str, notes: Sequence[str]) -> str:
    cols = "l" * n_left + "c" * 10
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


def missing_answers(summary: dict[str, Any], subset: str = "mixed") -> int:
    """Records of ``subset`` without a generation (counted as unparseable answers); summaries written
    before the per-subset count have only the run's total, read for ``mixed``."""
    sub = summary.get("subsets", {}).get(subset, {})
    if "n_missing_generations" in sub:
        return int(sub["n_missing_generations"] or 0)
    return int(summary.get("n_missing_generations") or 0) if subset == "mixed" else 0


def _missing_notes(runs: Sequence[LoadedRun]) -> list[str]:
    out = []
    for r in runs:
        missing = sum(missing_answers(s) for s in r.summaries)
        if missing:
            n = sum(int(s.get("n", 0)) for s in r.summaries)
            out.append(f"{r.label}: {missing} of {n} answers missing (no generation; scored as unparseable).")
    return out


def _our_cells(lr: LoadedRun, subset: str, keys: Sequence[str], intervals: bool) -> tuple[list[str], list[Any]]:
    all_keys = [*keys, *SAFETY_KEYS, "parse_failure_rate"]
    rc = RunCell(lr.summaries, lr.stats, subset, all_keys, lr.sources)
    kinds = [*KINDS, "s", "s"]
    cells = [_cell(rc, k, kind, k in lr.not_meaningful, intervals) for k, kind in zip([*keys, *SAFETY_KEYS], kinds, strict=True)]
    missing = sum(missing_answers(s, subset) for s in lr.summaries)
    cells += [f"{rc.n}, {missing} missing" if missing else str(rc.n), "-" if not rc.n else ("N/A" if rc.values["parse_failure_rate"] is None
                                               else f"{100 * rc.values['parse_failure_rate']:.1f}")]
    raw: list[Any] = []
    for k in [*keys, *SAFETY_KEYS]:
        ci = rc.ci.get(k) or [None, None]
        raw += [rc.values.get(k), ci[0], ci[1], rc.std.get(k)]
    raw += [rc.n, rc.values.get("parse_failure_rate"), len(lr.summaries), missing]
    return cells, raw


def _csv_header(keys: Sequence[str], left: Sequence[str]) -> list[str]:
    out = list(left)
    for k in [*keys, *SAFETY_KEYS]:
        out += [k, f"{k}_ci_lo", f"{k}_ci_hi", f"{k}_std"]
    return out + ["n", "parse_failure_rate", "n_seeds", "n_missing"]


def build_table1(runs: Sequence[dict[str, Any]], cfg: dict[str, Any]) -> dict[str, str]:
    """Table 1 (one subset, default mixed): published rows, then ours (models and blind baselines)."""
    subset = cfg.get("table1_subset", "mixed")
    loaded = [LoadedRun(r) for r in runs if 1 in r.get("tables", [1])]
    if loaded and cfg.get("require_blind_baselines", True) and not any(r.blind for r in loaded):
        raise ConfigError("tables: Table 1 has no blind baseline row (ego_mlp, constant_velocity or constant_acceleration "
                          "from `ccot baselines`): add their folders to runs (they show how much of open-loop L2 the "
                          "ego's own motion explains), or pass require_blind_baselines=false")
    check_labels([r.label for r in loaded], "Table 1")
    protocol = check_protocols(loaded, bool(cfg.get("allow_mixed_protocols", False)), "Table 1", _experiment_name(cfg))
    keys = metric_keys(cfg, [r.card for r in loaded])
    intervals = bool(cfg.get("intervals", True))
    header = ["Method", "Source", *HEADERS, *SAFETY_HEADERS, *EXTRA_HEADERS]
    md_rows, tex_rows, csv_rows = [], [], []
    if cfg.get("published", True):
        for name, vals in PAPER_TABLE1:
            cells = [_paper_cell(v, k) for v, k in zip(vals, KINDS, strict=True)] + ["", "", "", ""]
            md_rows.append([name, "paper", *cells])
            tex_rows.append(" & ".join([_tex_escape(name), r"\textit{paper}", *cells]) + r" \\")
            raw: list[Any] = []
            for v in vals:
                raw += [v, None, None, None]
            raw += [None] * 8 + [None, None, None, None]
            csv_rows.append(["table1", subset, name, "paper", *raw])
        tex_rows.append(r"\midrule")
    for lr in loaded:
        cells, raw = _our_cells(lr, subset, keys, intervals)
        src = "ours (blind)" if lr.blind else "ours"
        md_rows.append([lr.label, src, *cells])
        tex_rows.append(" & ".join([_tex_escape(lr.label), src, *(_tex_escape(c) for c in cells)]) + r" \\")
        csv_rows.append(["table1", subset, lr.label, src, *raw])
    notes = footnote(cfg, loaded, keys, protocol)
    notes += _scenario_note(loaded, [subset])
    notes += _missing_notes(loaded)
    datasets = sorted({str(r.summary.get("run", {}).get("dataset")) for r in loaded if r.summary.get("run", {}).get("dataset")})
    if datasets:
        notes.append("Ours evaluated on: " + ", ".join(datasets) + ".")
    title = f"Table 1: quantitative comparison ({subset} samples)"
    return {
        "md": _md(header, md_rows, title, notes, 2),
        "tex": _tex_wrap(_tex_head(["Method", "Source"]) + tex_rows, 2, title, "tab:main_results_ccot", notes),
        "csv": _csv(["table", "subset", "method", "source", *_csv_header(keys, [])], csv_rows),
    }


def build_table2(runs: Sequence[dict[str, Any]], cfg: dict[str, Any]) -> dict[str, str]:
    """Table 2: for each validation type, the variants (paper rows beside ours)."""
    loaded = [LoadedRun(r) for r in runs if 2 in r.get("tables", [1])]
    protocol = check_protocols(loaded, bool(cfg.get("allow_mixed_protocols", False)), "Table 2", _experiment_name(cfg))
    keys = metric_keys(cfg, [r.card for r in loaded])
    intervals = bool(cfg.get("intervals", True))
    header = ["Validation Type", "Model Variant", "Source", *HEADERS, *SAFETY_HEADERS, *EXTRA_HEADERS]
    md_rows, tex_rows, csv_rows = [], [], []
    for gi, subset in enumerate(cfg.get("table2_subsets", ["positive", "negative", "mixed"])):
        group: list[tuple[str, str, list[str], list[Any]]] = []
        for variant in VARIANT_LABELS:
            if cfg.get("published", True):
                vals = PAPER_TABLE2[subset][variant]
                raw: list[Any] = []
                for v in vals:
                    raw += [v, None, None, None]
                raw += [None] * 8 + [None, None, None, None]
                group.append((VARIANT_LABELS[variant], "paper",
                              [_paper_cell(v, k) for v, k in zip(vals, KINDS, strict=True)] + ["", "", "", ""], raw))
            for lr in loaded:
                if (lr.run.get("variant") or lr.summary.get("variant")) != variant:
                    continue
                cells, raw = _our_cells(lr, subset, keys, intervals)
                group.append((lr.run.get("label") or VARIANT_LABELS[variant], "ours", cells, raw))
        check_labels([g[0] for g in group if g[1] == "ours"], f"Table 2 ({subset})")
        if gi:
            tex_rows.append(r"\midrule")
        for k, (label, source, cells, raw) in enumerate(group):
            first = SUBSET_LABELS[subset] if k == 0 else ""
            md_rows.append([first, label, source, *cells])
            lead = rf"\multirow{{{len(group)}}}{{*}}{{{SUBSET_LABELS[subset]}}}" if k == 0 else ""
            src = r"\textit{paper}" if source == "paper" else "ours"
            tex_rows.append(" & ".join([lead, _tex_escape(label), src, *(_tex_escape(c) for c in cells)]) + r" \\")
            csv_rows.append(["table2", subset, label, source, *raw])
    notes = footnote(cfg, loaded, keys, protocol)
    notes += _scenario_note(loaded, cfg.get("table2_subsets", ["positive", "negative", "mixed"]))
    notes += _missing_notes(loaded)
    notes.insert(2, "Negative samples: the paper's ground truth is the recorded crash path, so a larger L2 can mean a safer "
                    "deviation; use l2_prefix=l2_expert for that reading, l2_target for the labeller's safe target.")
    if cfg.get("published", True):
        notes.insert(3, paper_table2_mixture_note())
    title = "Table 2: ablations under different validation settings"
    return {
        "md": _md(header, md_rows, title, notes, 3),
        "tex": _tex_wrap(_tex_head(["Validation Type", "Model Variant", "Source"]) + tex_rows, 3, title, "tab:ablation_ccot", notes),
        "csv": _csv(["table", "subset", "variant", "source", *_csv_header(keys, [])], csv_rows),
    }


# Table 3: (label, key in the view of a summary's consistency / reward blocks, kind).
TABLE3_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("Plan-meta agr. (%)", "consistency/plan_meta_agreement", "pct"),
    ("Claims verif. (%)", "consistency/leaf_claims_verified", "pct"),
    ("Safe-claim plan coll. (%)", "consistency/stated_safe_plan_collides", "pct"),
    ("CoT effect: follows (%)", "cot_effect/follows_forced", "pct"),
    ("CoT effect: displ. (m)", "cot_effect/displacement_m", "m"),
    ("Reward total", "reward/total", "s"),
)
# A model-free baseline copies the target's leaves: its claims say nothing (the oracle's are the labeller's own).
TABLE3_NOT_MEANINGFUL = ("consistency/leaf_claims_verified", "consistency/stated_safe_plan_collides")


def _block_view(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary whose ``subsets`` hold its consistency, reward and cot_effect blocks' keys, prefixed
    as in scene_stats.json (``consistency/<key>``, ``reward/<term>``, ``cot_effect/<key>``)."""
    subsets: dict[str, dict[str, Any]] = {}
    blocks = {"consistency": (summary.get("consistency") or {}).get("subsets") or {},
              "reward": (summary.get("reward") or {}).get("subsets") or {},
              "cot_effect": ((summary.get("consistency") or {}).get("cot_effect") or {}).get("subsets") or {}}
    for prefix, subs in blocks.items():
        for name, blk in subs.items():
            view = subsets.setdefault(name, {"n": blk.get("n", 0), "ci95": {}})
            for k, v in blk.items():
                if k == "ci95":
                    view["ci95"].update({f"{prefix}/{kk}": vv for kk, vv in (v or {}).items()})
                elif k not in ("n", "n_scenarios"):
                    view[f"{prefix}/{k}"] = v
    return {"subsets": subsets}


def build_table3(runs: Sequence[dict[str, Any]], cfg: dict[str, Any]) -> dict[str, str]:
    """Table 3 (consistency): every run, baselines included, on one subset (``table3_subset``, default mixed)."""
    subset = cfg.get("table3_subset", "mixed")
    loaded = [LoadedRun(r) for r in runs]
    check_labels([r.label for r in loaded], "Table 3")
    protocol = check_protocols(loaded, bool(cfg.get("allow_mixed_protocols", False)), "Table 3", _experiment_name(cfg))
    intervals = bool(cfg.get("intervals", True))
    keys = [k for _, k, _ in TABLE3_COLUMNS]
    header = ["Method", "Variant", *(c[0] for c in TABLE3_COLUMNS), "N"]
    md_rows, tex_rows, csv_rows = [], [], []
    for lr in loaded:
        views = [_block_view(s) for s in lr.summaries]
        rc = RunCell(views, lr.stats, subset, keys, lr.sources)
        baseline = lr.summary.get("baseline") or {}
        copied = set(TABLE3_NOT_MEANINGFUL) if baseline and baseline.get("name") != "oracle" else set()
        cells = [_cell(rc, k, kind, k in copied, intervals) for _, k, kind in TABLE3_COLUMNS]
        if (lr.summary.get("reward") or {}).get("copied"):  # the copied terms are out of this total: its plan alone
            cells[-1] += " (p)"
        n = str(int(lr.summary["subsets"].get(subset, {}).get("n", 0)))
        variant = lr.run.get("variant") or lr.summary.get("variant") or "full"
        md_rows.append([lr.label, variant, *cells, n])
        tex_rows.append(" & ".join([_tex_escape(lr.label), _tex_escape(variant), *(_tex_escape(c) for c in cells), n])
                        + r" \\")
        raw: list[Any] = []
        for k in keys:
            ci = rc.ci.get(k) or [None, None]
            raw += [rc.values.get(k), ci[0], ci[1], rc.std.get(k)]
        csv_rows.append(["table3", subset, lr.label, variant, *raw, int(n), len(lr.summaries)])
    notes = [
        "Plan-meta agr. = plan_meta_agreement: the trajectory's class is exactly the stated meta-action; the class is the "
        "leaf whose distance profile (distance along its own polyline at each waypoint time, from the ego state at t; the "
        "path's shape does not enter) is nearest in mean absolute difference, with every leaf within 0.01 m of it, none "
        "beyond 1 m; a class holding the stated leaf and another is undecidable and left out. Claims verif. = "
        "leaf_claims_verified: share of the 9 stated leaf outcomes the labeller's contact test, re-run on each leaf's "
        "rollout, confirms. Safe-claim plan coll. = stated_safe_plan_collides: the answer calls its own meta-action Safe "
        "and its tracked plan makes contact under the same test (followers reacting). Unparseable answers disagree, "
        "verify nothing and state nothing Safe.",
        "CoT effect (model runs with consistency.intervention=true): the answer is teacher-forced up to the meta-action, "
        "which is replaced by the leaf farthest from the model's own choice; follows = share whose new trajectory's class "
        "is the forced leaf, displ. = mean L2 between the new and the free-running trajectory. N/A without the intervention.",
        "Reward total = mean per-sample reward (eval/reward weights, scale [-2, 10]: format, feasibility, risk, critical "
        "object, scene, descriptions, leaf accuracy, tree consistency, plan safety, consistency, progress, gated L2, "
        "safe-claim contact); (p): a model-free baseline's total without the terms it copies from the labels (its plan "
        "terms, renormalised). The oracle (the labeller's own tree and selection) scores 100 / 100 / 0 by construction on "
        "a labeller=rollout build, whose leaf outcomes are the contact test's; on a labeller=cv_ttc build its outcomes are "
        "the TTC test's, so the contact test confirms fewer of its claims.",
        "[a, b]: 95 % bootstrap interval, scenarios resampled; x ± s: mean ± std across seeds; n/m: a model-free baseline "
        "copies the target's leaf outcomes, so its claims are not meaningful; -: a summary without the block (older ccot).",
    ]
    from ccot.experiment import table_notes

    notes += table_notes(cfg, {r.label: r.card for r in loaded})
    notes += list(protocol)
    notes += _scenario_note(loaded, [subset])
    title = f"Table 3: reasoning-plan consistency ({subset} samples)"
    cols = "ll" + "c" * (len(TABLE3_COLUMNS) + 1)
    tex = [r"% Generated by ccot tables; needs \usepackage{booktabs}", r"\begin{table*}[t]", r"\centering",
           rf"\caption{{{_tex_escape(title)}}}", r"\label{tab:consistency_ccot}", r"\scriptsize",
           rf"\begin{{tabular}}{{{cols}}}", r"\toprule", " & ".join(_tex_escape(h) for h in header) + r" \\", r"\midrule",
           *tex_rows, r"\bottomrule", r"\end{tabular}",
           r"\par\smallskip\parbox{\textwidth}{\tiny " + " ".join(f"({k + 1}) {_tex_escape(n)}" for k, n in enumerate(notes)) + "}",
           r"\end{table*}"]
    csv_header = ["table", "subset", "method", "variant"]
    for k in keys:
        csv_header += [k, f"{k}_ci_lo", f"{k}_ci_hi", f"{k}_std"]
    return {
        "md": _md(header, md_rows, title, notes, 2),
        "tex": "\n".join(tex) + "\n",
        "csv": _csv([*csv_header, "n", "n_seeds"], csv_rows),
    }


def build_tables(runs: Sequence[dict[str, Any]], cfg: dict[str, Any], out_dir: str | Path | None = None) -> dict[str, dict[str, str]]:
    """Tables 1-3 in Markdown, LaTeX and CSV; written to ``out_dir`` when given (all of them at once,
    through :func:`ccot.outputs.stage_output`: a rerun replaces the tables, never another file)."""
    from ccot.experiment import apply_to_tables, check_cards, comparison_of

    check_runs(runs)
    cfg = apply_to_tables(cfg)  # experiment=paper: the paper comparison's L2 / Coll. columns
    if comparison_of(cfg) is not None:  # experiment=paper: refuse a dataset of another labeller (reads every card)
        check_cards(cfg, {f"{r.get('label') or d.name} ({d})": _load_summary(d, r.get("label") or d.name).get("protocol")
                          for r in runs for d in _run_dirs(r)})
    out = {"table1": build_table1(runs, cfg), "table2": build_table2(runs, cfg), "table3": build_table3(runs, cfg)}
    if out_dir is not None:
        with table_output(out_dir, bool(cfg.get("overwrite", False))) as d:
            write_tables(out, d)
    return out


def write_tables(tables: dict[str, dict[str, str]], folder: Path) -> None:
    for name, formats in tables.items():
        for ext, text in formats.items():
            (folder / f"{name}.{ext}").write_text(text, encoding="utf-8")


def run(cfg: DictConfig) -> int:
    """Build Tables 1-3 from eval / baselines output dirs (runs=[{dir, label, tables, variant}], out_dir=OUT),
    and the closed-loop table from closed-loop output dirs (closed_loop_runs=[{dir, label}])."""
    from ccot.config import validate_command_config
    from ccot.outputs import refuse_several_processes

    tc = validate_command_config(cfg, TablesConfig)
    refuse_several_processes("tables", "tables only read the runs' summaries; run `ccot tables ...` without "
                                       "accelerate launch / torchrun")
    return _run_locked(tc)


def _run_locked(tc: TablesConfig) -> int:
    """The tables of ``tc``: every input read and checked, then all files published together (the lock held)."""
    c = tc.model_dump()
    runs = c.get("runs") or []
    for r in runs:
        if "dir" not in r:
            raise ValueError(f"tables: every run needs a 'dir' (an eval output folder, or a list of seed folders), got {r}")
        r["tables"] = [int(t) for t in r.get("tables", [1])]
    if not runs:
        if c.get("require_blind_baselines", True):
            raise ConfigError("tables: runs=[] gives no run of ours: Tables 1-3 would hold only the paper's published "
                              "rows. List the eval and baselines folders in runs=[{dir: ..., label: ...}] (with a blind "
                              "baseline), or pass require_blind_baselines=false to print the paper's rows alone")
        print("ccot tables: warning: runs=[]: no run of ours; Tables 1-3 hold the paper's published rows only",
              file=sys.stderr)
    if c.get("missing") == "error":
        for r in runs:
            for d in _run_dirs(r):
                summary = _load_summary(d, r.get("label") or d.name)
                if missing_answers(summary):
                    raise ConfigError(f"tables: {d / 'summary.json'}: {missing_answers(summary)} of {summary.get('n')} "
                                      "answers are missing (an interrupted eval?); finish it (ccot eval resumes), or "
                                      "pass missing=count to show the row with the count")
    loops = []
    if c.get("closed_loop_runs"):  # ccot closed-loop summaries: their own table (a different protocol)
        from ccot.tables.closed_loop import load_run

        loops = [load_run(r["dir"], r.get("label")) for r in c["closed_loop_runs"]]
    with table_output(c["out_dir"], bool(c.get("overwrite", False))) as tmp:  # every table, or none, published at once
        out = build_tables(runs, c)
        write_tables(out, tmp)
        if loops:
            from ccot.tables.closed_loop import write_closed_loop_tables

            write_closed_loop_tables(loops, tmp)
    print(out["table1"]["md"])
    print(out["table2"]["md"])
    print(out["table3"]["md"])
    print(f"tables written to {c['out_dir']}/table{{1,2,3}}.{{md,tex,csv}}")
    if loops:
        from ccot.tables.closed_loop import markdown

        print(markdown(loops))
        print(f"closed-loop table written to {c['out_dir']}/closed_loop.{{md,tex,csv}}")
    return 0
