"""How often straight constant-speed plans touch an actor, under the safety scores' contact test.

    python scripts/fast_plan_contacts.py DATASET [DATASET ...] [--speeds 10 40 140 300]

For every window (train and val) of each ``ccot build`` output: a plan straight ahead at each speed
(waypoints every 0.5 s), and the record's own target, scored by ``ccot.scoring.safety.safety_scores``
(tracked at 0.1 s, the labeller's contact test, followers reacting). Printed per dataset and plan:
the share of windows in contact (``plan_contact``) and the mean ``pdm_nc``. Run it with another
ccot first on ``PYTHONPATH`` to compare two versions of the contact test on the same records.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ccot.constants import NUM_WAYPOINTS, WAYPOINT_DT_S
from ccot.eval.io import load_records
from ccot.idm import IDMParams
from ccot.labels.rollout import FollowerRule
from ccot.scoring.protocol import SafetyConfig
from ccot.scoring.safety import prepare_safety, safety_scores


def report(dataset: Path, speeds: list[float]) -> str:
    records = load_records(dataset, "train") + load_records(dataset, "val")
    cfg = SafetyConfig()
    prepared = [prepare_safety(r, cfg) for r in records]
    readable = np.ones(len(records), dtype=bool)
    times = WAYPOINT_DT_S * np.arange(1, NUM_WAYPOINTS + 1)
    plans = {f"{v:g} m/s": np.broadcast_to(np.column_stack([v * times, np.zeros(NUM_WAYPOINTS)]), (len(records), NUM_WAYPOINTS, 2))
             for v in speeds}
    plans["target"] = np.array([r["target"]["action_planning"]["trajectory"] for r in records], dtype=np.float64)
    parts = []
    for name, waypoints in plans.items():
        out = safety_scores(prepared, np.ascontiguousarray(waypoints), readable, cfg, IDMParams(), FollowerRule())
        parts.append(f"{name}: contact {out['plan_contact'].mean():.3f}, pdm_nc {out['pdm_nc'].mean():.3f}")
    return f"{dataset} ({len(records)} windows) | " + " | ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", type=Path, nargs="+")
    ap.add_argument("--speeds", type=float, nargs="+", default=[10.0, 40.0, 140.0, 300.0], help="[m/s]")
    args = ap.parse_args()
    for dataset in args.datasets:
        print(report(dataset, args.speeds))


if __name__ == "__main__":
    main()
