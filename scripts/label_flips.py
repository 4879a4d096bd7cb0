"""Label flips between two builds of the same scenarios (e.g. before and after a labeller change).

    python scripts/label_flips.py OLD_DATASET NEW_DATASET [--show 10]

Both folders are ``ccot build`` outputs of the same ``data_root`` (records matched by id over
train, val and test). Printed: how many windows, leaves (Safe/Unsafe, first contact time), expert
outcomes, target sources, selected meta-actions, risk levels and critical objects differ, then the
first ``--show`` differing windows with what changed.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from ccot import jsonl


def read_records(folder: Path) -> dict[str, dict]:
    """Every record of the build's splits, by id."""
    return {rec["id"]: rec for split in ("train", "val", "test") if (folder / f"{split}.jsonl").exists()
            for rec in jsonl.read_records(folder / f"{split}.jsonl")}


def window_changes(old: dict, new: dict) -> list[str]:
    """What differs between two labellings of one window, one phrase each."""
    a, b = old["labels"], new["labels"]
    changes = []
    for la, lb in zip(a["leaves"], b["leaves"], strict=True):
        name = f"{la['short']}-{la['long']}"
        if la["safe"] != lb["safe"]:
            changes.append(f"leaf {name} {'Safe' if la['safe'] else 'Unsafe'} -> {'Safe' if lb['safe'] else 'Unsafe'}"
                           f" ({la['min_ttc_s']} -> {lb['min_ttc_s']} s)")
        elif la["min_ttc_s"] != lb["min_ttc_s"]:
            changes.append(f"leaf {name} first contact {la['min_ttc_s']} -> {lb['min_ttc_s']} s")
    if a["expert_safe"] != b["expert_safe"] or a["expert_min_ttc_s"] != b["expert_min_ttc_s"]:
        changes.append(f"expert {a['expert_safe']}/{a['expert_min_ttc_s']} -> {b['expert_safe']}/{b['expert_min_ttc_s']}")
    if a["target_source"] != b["target_source"]:
        changes.append(f"target_source {a['target_source']} -> {b['target_source']}")
    sel_a, sel_b = (a["selected_leaf"]["short"], a["selected_leaf"]["long"]), (b["selected_leaf"]["short"], b["selected_leaf"]["long"])
    if sel_a != sel_b:
        changes.append(f"meta-action {'-'.join(sel_a)} -> {'-'.join(sel_b)}")
    risk_a, risk_b = old["target"]["risk_estimation"], new["target"]["risk_estimation"]
    if risk_a != risk_b:
        changes.append(f"risk {risk_a['level']}/{risk_a['min_ttc_s']} -> {risk_b['level']}/{risk_b['min_ttc_s']}")
    if a["critical_object"] != b["critical_object"]:
        changes.append(f"critical object {a['critical_object']} -> {b['critical_object']}")
    return changes


def compare(old_dir: Path, new_dir: Path, show: int) -> None:
    old, new = read_records(old_dir), read_records(new_dir)
    if set(old) != set(new):
        raise SystemExit(f"label_flips: the builds hold different windows ({len(set(old) ^ set(new))} ids differ)")
    counts: Counter[str] = Counter()
    shown = 0
    for rid in sorted(old):
        changes = window_changes(old[rid], new[rid])
        leaves = zip(old[rid]["labels"]["leaves"], new[rid]["labels"]["leaves"], strict=True)
        counts["leaves"] += 9
        counts["leaf_outcome"] += sum(la["safe"] != lb["safe"] for la, lb in leaves)
        for key in ("expert", "target_source", "meta-action", "risk", "critical object"):
            counts[key] += any(c.startswith(key) for c in changes)
        counts["leaf_time_only"] += sum(c.startswith("leaf") and "first contact" in c for c in changes)
        counts["windows_changed"] += bool(changes)
        if changes and shown < show:
            print(f"  {rid}: " + "; ".join(changes))
            shown += 1
    print(f"{len(old)} windows, {counts['windows_changed']} changed | leaves: {counts['leaf_outcome']} of "
          f"{counts['leaves']} flipped, {counts['leaf_time_only']} first-contact times moved | expert outcomes "
          f"{counts['expert']} | target_source {counts['target_source']} | meta-actions {counts['meta-action']} | "
          f"risk {counts['risk']} | critical objects {counts['critical object']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--show", type=int, default=10, help="differing windows to list")
    args = ap.parse_args()
    compare(args.old, args.new, args.show)


if __name__ == "__main__":
    main()
