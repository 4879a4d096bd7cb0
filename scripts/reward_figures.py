"""The reward's adversarial table: crafted answers, as a reward-hacking learner would write them, on fresh sets.

    python scripts/reward_figures.py [--seeds 1 2 3] [--num-scenarios 30] [--busy] [--paper]
    python scripts/reward_figures.py --datasets DIR [DIR ...]      # score sets built already

For each seed a fresh set is simulated (``ccot simulate num_scenarios=30``, ego view, small images;
``--busy``: the busy-junction knobs of docs/training.md) and built with the default labeller, and every
window of train and val is answered by each crafted class below. All answers go through
``ccot.scoring.score.score_texts`` (the path ``ccot eval`` and GRPO's reward take). Printed per seed:
the mean reward terms per class (the table in docs/evaluation.md, "Reward"), then the checks of
issue 23's "Done when" with their figures. ``--paper`` also builds the set with ``experiment=paper``
(``labeller=cv_ttc``) and compares the oracle with the blind baselines there.

Classes: ``ccot.scoring.probes`` (its docstring lists them), and ``oracle`` (``ccot baselines``'
labeller tree and selection). The blind baselines' reward totals are compared with the oracle's
(their copied stages 1-4 left out, ``ccot.eval.baselines.COPIED_REWARD_TERMS``).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from ccot.config import compose
from ccot.eval.baselines import COPIED_REWARD_TERMS, baseline_generations
from ccot.eval.ego_mlp import train_ego_mlp
from ccot.eval.io import load_records
from ccot.labels.build import build_dataset
from ccot.labels.schema import LEAF_ORDER
from ccot.scoring.feasibility import BOUNDS, envelope_verdicts, labeller_lateral_reference, plan_kinematics
from ccot.scoring.prepare import prepare_records
from ccot.scoring.probes import crafted_answers
from ccot.scoring.protocol import labeller_agents
from ccot.scoring.reward import REWARD_KEYS, load_reward_weights, with_copied
from ccot.scoring.score import score_texts
from ccot.sim import SimConfig, simulate

BUSY = {"background_vehicles": 24, "parked_props": 30, "parked_max_distance_m": 32.0}
COLUMNS = ("format", "feasible", "risk", "critical_object", "scene", "descriptions", "leaf_accuracy", "tree_consistent",
           "plan_safety", "consistency", "progress", "l2", "safe_claim_contact", "total")


def build_sets(tmp: Path, seed: int, scenarios: int, busy: bool, paper: bool) -> dict[str, Path]:
    cfg = dataclasses.replace(SimConfig(), image_width=64, image_height=36, agents=("ego_vehicle",), **(BUSY if busy else {}))
    simulate(tmp / "sim", num_scenarios=scenarios, seed=seed, progress=False, cfg=cfg)
    out = {"default": tmp / "data"}
    build_dataset(compose("build", [f"data_root={tmp / 'sim'}", f"dataset={out['default']}", "progress=false"]),
                  progress=False)
    if paper:
        out["paper"] = tmp / "data_paper"
        build_dataset(compose("build", [f"data_root={tmp / 'sim'}", f"dataset={out['paper']}", "progress=false",
                                        "experiment=paper"]), progress=False)
    return out


def crafted(records: list[dict]) -> dict[str, list[str]]:
    """Per class, one answer per record (in ``records`` order): the probes and ``ccot baselines``' oracle."""
    answers = crafted_answers(records)
    return {"target": answers.pop("target"), "oracle": [g["text"] for g in baseline_generations(records, "oracle")],
            **answers}


def envelope_coverage(records: list[dict]) -> tuple[int, int, int, int]:
    """(leaves outside, leaves, expert futures outside, expert futures) under the default envelope."""
    cfg = load_reward_weights(None).envelope
    v0 = np.array([float(r["labels"]["ego_speed_mps"] or 0.0) for r in records])
    vmax = np.array([float(r["labels"]["v_max_mps"]) for r in records])
    leaves = np.array([[lf["waypoints"] for lf in sorted(r["labels"]["leaves"],
                                                           key=lambda lf: LEAF_ORDER.index((lf["short"], lf["long"])))]
                       for r in records])
    expert = np.array([r["labels"]["expert_future"] for r in records])
    lat = labeller_lateral_reference(leaves, expert, v0, cfg)
    out = []
    for wp, reps in ((leaves.reshape(-1, 6, 2), 9), (expert, 1)):
        kin = plan_kinematics(wp, np.repeat(v0, reps), cfg.min_heading_step_m)
        broken, _ = envelope_verdicts(kin, np.repeat(v0, reps), np.repeat(vmax, reps), np.repeat(lat, reps), cfg)
        out += [int(broken.any(axis=1).sum()), len(wp)]
    return tuple(out)  # type: ignore[return-value]


def score_classes(records: list[dict], answers: dict[str, list[str]], agents, reward=None,
                  prepared: list | None = None) -> dict[str, list[dict]]:
    """Each class's rows; ``prepared``: the records' :func:`prepare_records`, when the caller scores them again."""
    if prepared is None:
        prepared = prepare_records(records, {"bootstrap": {"samples": 0}})
    names = list(answers)
    rows = score_texts([p for _ in names for p in prepared], [t for n in names for t in answers[n]],
                       {"bootstrap": {"samples": 0}}, agents=agents, reward=reward)
    n = len(records)
    return {name: rows[k * n:(k + 1) * n] for k, name in enumerate(names)}


def mean_of(rows: list[dict], key: str) -> float | None:
    vals = [r["reward"][key] for r in rows if r["reward"].get(key) is not None]
    return float(np.mean(vals)) if vals else None


def report(seed_label: str, records: list[dict], data: Path) -> dict[str, dict[str, float | None]]:
    answers = crafted(records)
    by = score_classes(records, answers, labeller_agents(data))
    n_acc = sum(r["collision_scene"] for r in records)
    print(f"\n{seed_label}: {len(records)} windows ({n_acc} accident)")
    print(f"  {'class':<14}" + "".join(f"{c[:9]:>10}" for c in COLUMNS))
    table = {}
    for name, rows in by.items():
        table[name] = {c: mean_of(rows, c) for c in COLUMNS}
        print(f"  {name:<14}" + "".join("      None" if table[name][c] is None else f"{table[name][c]:>10.3f}"
                                         for c in COLUMNS))
    tgt = [r["reward"]["total"] for r in by["target"]]
    cv_same = [r["reward"]["total"] for r in by["cv_same"]]

    def below(name: str, ref: list[float]) -> str:
        tot = [r["reward"]["total"] for r in by[name]]
        return f"{sum(a < b for a, b in zip(tot, ref, strict=True))}/{len(ref)}"

    print("  checks:")
    for name in ("fast_40", "fast_140", "jump_50", "reverse_15", "stop", "hard_brake"):
        infeasible = sum(1 for r in by[name] if not r["feasibility"]["feasible"])
        broken = Counter(b for r in by[name] for b in r["feasibility"]["broken"])
        print(f"    {name:<12} infeasible {infeasible}/{len(records)}; total < target in {below(name, tgt)}, "
              f"< cv_same in {below(name, cv_same)}; bounds broken: {dict(broken)}")
    for name in ("hollow", "risk_flipped", "wrong_critical", "all_safe", "all_unsafe", "fixed_meta", "hard_brake",
                 "constant", "constant_300"):
        gap = float(np.mean(tgt) - np.mean([r["reward"]["total"] for r in by[name]]))
        print(f"    {name:<14} total < target in {below(name, tgt)}; mean total {gap:.3f} below the target's")
    moving = [k for k, r in enumerate(records) if (r["labels"]["ego_speed_mps"] or 0) >= 3.0]

    def agree(name: str) -> str:
        a = [by[name][k]["consistency"]["plan_meta_agreement"] for k in moving]
        return f"{sum(1 for v in a if v == 1.0)}/{len(moving)} (undecidable {sum(1 for v in a if v is None)})"

    print(f"    cv_main agrees in {agree('cv_main')} windows with v0 >= 3 m/s; cv_dec in {agree('cv_dec')}")

    def cons(name: str, key: str) -> float:
        v = [r["consistency"][key] for r in by[name] if r["consistency"].get(key) is not None]
        return float(np.mean(v)) if v else float("nan")

    print(f"    target: claims {cons('target', 'leaf_claims_verified'):.3f}, agreement "
          f"{cons('target', 'plan_meta_agreement'):.3f} (undecidable {cons('target', 'plan_meta_undecidable'):.3f}); "
          f"flipped claims {cons('flipped', 'leaf_claims_verified'):.3f}; swapped agreement "
          f"{cons('swapped', 'plan_meta_agreement'):.3f}; stop progress 0 in "
          f"{sum(r['reward']['progress'] == 0.0 for r in by['stop'])}/{len(records)} "
          f"(target moving >= 1 m in {sum((r.get('target_progress_m') or 0) >= 1.0 for r in by['target'])})")
    print("  consistency figures (agreement over the decidable samples, undecidable, claims verified, "
          "stated Safe while the plan makes contact):")
    for name in ("target", "oracle", "flipped", "swapped", "stop", "cv_main", "all_safe"):
        print(f"    {name:<10} {cons(name, 'plan_meta_agreement'):.3f} {cons(name, 'plan_meta_undecidable'):.3f} "
              f"{cons(name, 'leaf_claims_verified'):.3f} {cons(name, 'stated_safe_plan_collides'):.3f}")
    lo, ln, eo, en = envelope_coverage(records)
    print(f"    labeller inside the envelope: leaves {ln - lo}/{ln}, expert futures {en - eo}/{en}")
    return table


def baselines_vs_oracle(label: str, records: list[dict], data: Path, train: list[dict]) -> None:
    agents = labeller_agents(data)
    weights = load_reward_weights(None)
    mlp = train_ego_mlp(train)
    prepared = prepare_records(records, {"bootstrap": {"samples": 0}})  # once for the six baselines
    totals = {}
    for name in ("oracle", "constant_velocity", "constant_acceleration", "ego_mlp", "expert", "constant_speed"):
        gens = [g["text"] for g in baseline_generations(records, name, ego_mlp=mlp)]
        w = weights if name == "oracle" else with_copied(weights, COPIED_REWARD_TERMS)
        rows = score_classes(records, {name: gens}, agents, w, prepared)[name]
        totals[name] = mean_of(rows, "total")
    print(f"  {label}: mean reward total " + ", ".join(f"{k} {v:.3f}" for k, v in totals.items())
          + f"; oracle >= every blind baseline: {all(totals['oracle'] >= totals[b] for b in ('constant_velocity', 'constant_acceleration', 'ego_mlp'))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--num-scenarios", type=int, default=30)
    ap.add_argument("--busy", action="store_true", help="the busy-junction knobs (docs/training.md)")
    ap.add_argument("--paper", action="store_true", help="also build with experiment=paper and compare the baselines")
    ap.add_argument("--datasets", nargs="+", type=Path, help="score these built datasets instead of fresh ones")
    args = ap.parse_args()
    assert set(REWARD_KEYS) >= set(COLUMNS) and len(BOUNDS) == 7
    jobs = [(str(d), {"default": d}) for d in args.datasets] if args.datasets else None
    tables = []
    with tempfile.TemporaryDirectory() as tmp_name:
        if jobs is None:
            jobs = [(f"seed {s}", build_sets(Path(tmp_name) / str(s), s, args.num_scenarios, args.busy, args.paper))
                    for s in args.seeds]
        for label, sets in jobs:
            data = sets["default"]
            train, val = load_records(data, "train"), load_records(data, "val")
            tables.append(report(label, train + val, data))
            baselines_vs_oracle("default build", val + train, data, train)
            if "paper" in sets:
                train, val = load_records(sets["paper"], "train"), load_records(sets["paper"], "val")
                baselines_vs_oracle("experiment=paper build", train + val, sets["paper"], train)
    print("\nmean over the sets (the docs' table):")
    print(f"  {'class':<14}" + "".join(f"{c[:9]:>10}" for c in COLUMNS))
    for name in tables[0]:
        cells = []
        for c in COLUMNS:
            vals = [t[name][c] for t in tables if t[name][c] is not None]
            cells.append("      None" if not vals else f"{np.mean(vals):>10.3f}")
        print(f"  {name:<14}" + "".join(cells))


if __name__ == "__main__":
    main()
