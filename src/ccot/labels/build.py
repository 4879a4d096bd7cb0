"""``ccot build``: DeepAccident (real or simulated) -> DeepAccident-CCoT JSONL records.

Stage contract: a DeepAccident root -> ``OUT/train.jsonl``, ``OUT/val.jsonl`` (and
``OUT/test.jsonl`` with the official split) and ``OUT/manifest.json``; the record format is in
docs/records.md. The same config and data give byte-identical files.
"""

from __future__ import annotations

import json
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from ccot import __version__
from ccot.config import config_hash, to_container
from ccot.data.deepaccident import LoaderConfig, discover_scenarios
from ccot.data.scan import ScanReport, iter_scenarios
from ccot.data.types import ScenarioRef
from ccot.labels.labeller import LabellerConfig, label_window
from ccot.labels.prompt import build_messages
from ccot.labels.schema import LEAF_ORDER, CCoTTarget
from ccot.labels.windows import analysis_frames, history_of, window_input


@dataclass(frozen=True)
class SplitConfig:
    mode: str = "random"  # random: scene-level, stratified, seeded | official: the dataset's split files
    val_fraction: float = 0.2  # random mode: share of scenario groups in val
    seed: int = 0

    @classmethod
    def from_cfg(cls, cfg) -> SplitConfig:
        sc = cls(mode=str(cfg.mode), val_fraction=float(cfg.val_fraction), seed=int(cfg.seed))
        if sc.mode not in ("random", "official"):
            raise ValueError(f"split.mode={sc.mode!r}; expected 'random' or 'official'")
        if not 0.0 < sc.val_fraction < 1.0:
            raise ValueError(f"split.val_fraction={sc.val_fraction}; expected a fraction in (0, 1)")
        return sc


def assign_splits(refs: list[ScenarioRef], cfg: SplitConfig) -> dict[str, str]:
    """Scenario name -> split. Twins (same name) and all agent views share a split.

    Random mode: groups with an accident recording and normal-only groups are shuffled
    separately (seeded) and ``val_fraction`` of each goes to val, so both splits keep the
    accident/normal ratio. Official mode: the split files (or split folders) decide; a scenario
    with no split, or whose twins disagree, is an error.
    """
    groups: dict[str, set[str]] = defaultdict(set)
    for ref in refs:
        groups[ref.name].add(ref.scenario_type)
    if cfg.mode == "official":
        out: dict[str, str] = {}
        for ref in refs:
            if ref.split is None:
                raise ValueError(f"split.mode=official but {ref.key} is in no split file or split folder")
            split = {"mini": "val"}.get(ref.split, ref.split)
            if out.setdefault(ref.name, split) != split:
                raise ValueError(f"split.mode=official: twins of {ref.name} lie in different splits")
        return out
    rng = np.random.default_rng(cfg.seed)
    out = {}
    accident = sorted(n for n, types in groups.items() if any(t.endswith("_accident") for t in types))
    normal = sorted(n for n in groups if n not in set(accident))
    for names in (accident, normal):
        order = [names[i] for i in rng.permutation(len(names))]
        n_val = int(round(cfg.val_fraction * len(order)))
        if len(order) >= 2:
            n_val = min(max(n_val, 1), len(order) - 1)
        for i, name in enumerate(order):
            out[name] = "val" if i < n_val else "train"
    return out


@dataclass
class BuildCounts:
    windows: Counter = field(default_factory=Counter)  # per split
    collision_windows: Counter = field(default_factory=Counter)
    unsafe_windows: Counter = field(default_factory=Counter)
    intervened_windows: Counter = field(default_factory=Counter)  # target from a leaf, not the expert
    leaf_outcomes: dict[str, Counter] = field(default_factory=lambda: {f"{s}-{lo}": Counter() for s, lo in LEAF_ORDER})
    meta_actions: Counter = field(default_factory=Counter)
    skipped_windows: Counter = field(default_factory=Counter)

    def add(self, split: str, record: dict[str, Any]) -> None:
        t = record["target"]
        self.windows[split] += 1
        self.collision_windows[split] += int(record["collision_scene"])
        self.unsafe_windows[split] += int(t["risk_estimation"]["level"] == "Unsafe")
        self.intervened_windows[split] += int(record["labels"]["target_source"] == "leaf")
        for leaf in t["counterfactual_reasoning"]:
            self.leaf_outcomes[f"{leaf['short']}-{leaf['long']}"][leaf["outcome"]] += 1
        ma = t["action_planning"]["meta_action"]
        self.meta_actions[f"{ma['short']}-{ma['long']}"] += 1

    def to_dict(self) -> dict[str, Any]:
        splits = sorted(self.windows)
        per = {s: {"windows": self.windows[s], "collision_scene_windows": self.collision_windows[s],
                   "unsafe_windows": self.unsafe_windows[s], "intervened_windows": self.intervened_windows[s]}
               for s in splits}
        total = {k: sum(v[k] for v in per.values()) for k in
                 ("windows", "collision_scene_windows", "unsafe_windows", "intervened_windows")}
        return {
            "total": total,
            "per_split": per,
            "leaf_outcomes": {k: {"Safe": v["Safe"], "Unsafe": v["Unsafe"]} for k, v in self.leaf_outcomes.items()},
            "meta_actions": dict(sorted(self.meta_actions.items())),
            "skipped_windows": dict(sorted(self.skipped_windows.items())),
        }


def counts_table(counts: dict[str, Any], scan: dict[str, Any]) -> str:
    """The human summary ``ccot build`` prints."""
    lines = ["split   windows  collision-scene  Unsafe  intervened"]
    rows = dict(counts["per_split"])
    rows["total"] = counts["total"]
    for split, c in rows.items():
        lines.append(f"{split:<7} {c['windows']:>7}  {c['collision_scene_windows']:>15}  {c['unsafe_windows']:>6}  "
                     f"{c['intervened_windows']:>10}")
    lines.append("leaf outcomes (Safe/Unsafe): " + ", ".join(
        f"{k} {v['Safe']}/{v['Unsafe']}" for k, v in counts["leaf_outcomes"].items()))
    lines.append("selected meta-actions: " + ", ".join(f"{k} {v}" for k, v in counts["meta_actions"].items()))
    skipped = counts["skipped_windows"]
    lines.append("skipped windows: " + (", ".join(f"{k}: {v}" for k, v in skipped.items()) if skipped else "none"))
    lines.append(f"scenarios: {scan['found']} found, {scan['loaded']} loaded, {len(scan['skipped'])} skipped")
    lines += [f"  SKIPPED {s['scenario']}: {s['reason']}" for s in scan["skipped"]]
    return "\n".join(lines)


def make_record(scenario, index: int, split: str, cfg: LabellerConfig) -> dict[str, Any]:
    """One JSONL record: inputs from the history only, target and labels from the full window."""
    target, labels = label_window(scenario, index, cfg)
    CCoTTarget.model_validate(target)  # the schema is checked before anything is written
    prompt_input = window_input(history_of(scenario, index), cfg.window)
    frame = int(scenario.frames[index])
    return {
        "id": f"{scenario.ref.scenario_type}/{scenario.name}/{scenario.agent}/{frame:03d}",
        "scenario": scenario.name,
        "scenario_type": scenario.ref.scenario_type,
        "agent": scenario.agent,
        "frame": frame,
        "split": split,
        "collision_scene": scenario.ref.is_accident,
        "messages": build_messages(prompt_input, cfg.prompt_params(), "full", target),
        "target": target,
        "labels": labels,
    }


def build_dataset(cfg: DictConfig, progress: bool = True) -> dict[str, Any]:
    """Build the dataset described by a ``build`` config; returns the manifest (also written)."""
    data_root = Path(cfg.data_root).resolve()
    out_dir = Path(cfg.out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not cfg.overwrite:
        raise FileExistsError(f"out_dir {out_dir} exists and is not empty; pass overwrite=true to replace it")
    labeller = LabellerConfig.from_cfg(cfg.labeller)
    split_cfg = SplitConfig.from_cfg(cfg.split)
    agents = list(cfg.agents)
    refs = discover_scenarios(data_root, agent=agents[0])
    splits = assign_splits(refs, split_cfg)
    scan = ScanReport(data_root)
    counts = BuildCounts()
    records: dict[str, list[dict[str, Any]]] = defaultdict(list)
    timing = Counter()
    for agent in agents:
        loader = LoaderConfig.from_cfg({**to_container(cfg.loader), "agent": agent})
        t_load = time.perf_counter()
        for scenario in iter_scenarios(refs, loader, scan, progress=progress, desc=f"build {agent}"):
            t0 = time.perf_counter()
            timing["load_s"] += t0 - t_load
            indices, skipped = analysis_frames(scenario, labeller.window)
            counts.skipped_windows.update(skipped)
            split = splits[scenario.name]
            for index in indices:
                record = make_record(scenario, index, split, labeller)
                records[split].append(record)
                counts.add(split, record)
            timing["label_s"] += time.perf_counter() - t0
            timing["windows"] += len(indices)
            t_load = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    split_names = ["train", "val"] + (["test"] if "test" in records else [])
    for split in split_names:
        rows = sorted(records.get(split, []), key=lambda r: (r["scenario_type"], r["scenario"], r["agent"], r["frame"]))
        with open(out_dir / f"{split}.jsonl", "w", encoding="utf-8") as fh:
            for row in rows:
                fh.write(json.dumps(row, ensure_ascii=False) + "\n")
    resolved = to_container(cfg)
    for key in ("overwrite", "progress", "out_dir"):  # where and how it ran, not what it built
        resolved.pop(key, None)
    manifest = {
        "ccot_version": __version__,
        "config": resolved,
        "config_hash": config_hash(resolved),
        "files": {s: f"{s}.jsonl" for s in split_names},
        "counts": counts.to_dict(),
        "scan": scan.to_dict(),
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2, ensure_ascii=False) + "\n")
    manifest["_timing"] = dict(timing)  # not written: timings would break byte-identical output
    return manifest


def run(cfg: DictConfig) -> int:
    """Build DeepAccident-CCoT: sliding windows, TTC risk, the 3x3 meta-action tree, five-stage JSON.

    Writes OUT/train.jsonl, OUT/val.jsonl and OUT/manifest.json and prints the counts table.
    """
    manifest = build_dataset(cfg, progress=bool(cfg.progress))
    timing = manifest.pop("_timing")
    print(counts_table(manifest["counts"], manifest["scan"]))
    wps = timing["windows"] / max(timing["label_s"], 1e-9)
    print(f"labelling {timing['windows']} windows took {timing['label_s']:.2f} s ({wps:.0f} windows/s); "
          f"loading {timing['load_s']:.2f} s")
    print(f"wrote {Path(cfg.out_dir).resolve()}/{{train,val}}.jsonl and manifest.json")
    return 0
