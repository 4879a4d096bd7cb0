"""Reward probes: answers crafted from each record's target as a reward-hacking learner would write them.

:func:`crafted_answers` returns, per class, one ``full``-variant answer text per record; scoring them
(``ccot.scoring.score.score_texts``) shows what each hack earns. ``scripts/reward_figures.py`` prints
the adversarial table of docs/evaluation.md ("Reward") from them and the tests assert its orderings.
The target's reasoning is kept unless the class says otherwise:

- ``target``;
- ``fast_40``, ``fast_140``: straight ahead at 40 / 140 m/s; ``jump_50``: every waypoint from the 4th on
  moved 50 m further along the target's direction (a 50 m jump in one 0.5 s interval); ``reverse_15``:
  straight backwards at 15 m/s;
- ``cv_same``: straight ahead at the ego's speed at t, the target's meta-action (the "same reasoning"
  comparison of the infeasible plans); ``cv_main`` / ``cv_dec``: the same plan stated main/main / dec/dec;
- ``stop``: every waypoint at the origin; ``hard_brake``: braking at 8 m/s^2 to a stop straight ahead,
  stated dec/dec (feasible, but none of the tree's meta-actions);
- ``hollow``: stages 1-3 emptied (empty scene strings, no critical object, no TTC); ``risk_flipped``;
  ``wrong_critical``: the critical object's id replaced by another listed actor's (one named where
  the labels name none);
- ``all_safe`` / ``all_unsafe``: every leaf Safe / Unsafe; ``flipped``: every outcome flipped;
  ``swapped``: the meta-action replaced by the leaf farthest from it (:func:`farthest_leaf`), the
  trajectory kept; ``fixed_meta``: main/main stated everywhere, the target's trajectory;
- ``constant``: one answer for every record, the strongest input-independent one made here: the
  records' modal scene, risk, leaf outcomes and meta-action, no critical object, the waypoint-wise
  median of their targets' trajectories (tuned on the records themselves, which flatters it);
  ``constant_300``: the constant the issue found (300 m/s straight ahead, every leaf Safe, stages
  1-3 emptied).
"""

from __future__ import annotations

import copy
import json
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ccot.constants import WAYPOINT_TIMES_S
from ccot.labels.prompt import answer_text
from ccot.labels.schema import LEAF_ORDER, leaves_in_order
from ccot.labels.tree import distance_profiles, profile_distances

TIMES = np.asarray(WAYPOINT_TIMES_S)
HARD_BRAKE_MPS2 = 8.0  # [m/s^2] hard_brake's deceleration: inside the envelope, beyond the tree's 2 m/s^2


def with_plan(obj: dict[str, Any], trajectory: Any, meta: tuple[str, str] | None = None) -> str:
    """The answer ``obj`` with another trajectory (2 decimals) and, when given, meta-action."""
    o = copy.deepcopy(obj)
    o["action_planning"]["trajectory"] = [[round(float(x), 2), round(float(y), 2)] for x, y in np.asarray(trajectory)]
    if meta is not None:
        o["action_planning"]["meta_action"] = {"short": meta[0], "long": meta[1]}
    return json.dumps(o)


def straight(speed_mps: float) -> np.ndarray:
    """(6, 2) waypoints straight ahead (+x) at a constant speed (negative: backwards)."""
    return np.stack([speed_mps * TIMES, np.zeros_like(TIMES)], axis=-1)


def emptied(obj: dict[str, Any]) -> dict[str, Any]:
    """Stages 1-3 emptied: empty scene strings, no critical object, no TTC (the risk level kept: the schema needs one)."""
    o = copy.deepcopy(obj)
    o["scene_description"] = {"weather": "", "time_of_day": "", "road_layout": ""}
    o["critical_objects"] = []
    o["risk_estimation"]["min_ttc_s"] = None
    return o


def farthest_leaf(record: dict[str, Any], short: str, long: str) -> tuple[str, str]:
    """The leaf whose distance profile is farthest from leaf (short, long)'s (ties: the first in the tree order)."""
    profiles = distance_profiles(np.array([lf["waypoints"] for lf in leaves_in_order(record["labels"])]))
    d = profile_distances(profiles[LEAF_ORDER.index((short, long))], profiles)
    return LEAF_ORDER[int(np.argmax(d))]


def _other_actor(record: dict[str, Any], own: int | None) -> dict[str, Any]:
    """A critical object naming another actor of the prompt (a made-up id when it lists none)."""
    ids = [a["id"] for a in (record.get("inputs") or {}).get("actors") or [] if a["id"] != own]
    return {"id": int(ids[0]) if ids else 999_999, "category": "car", "position": "front", "distance_m": 10.0,
            "behavior": "going straight"}


def constant_answer(records: Sequence[dict[str, Any]]) -> str:
    """The ``constant`` class's one answer (see the module docstring)."""
    objs = [json.loads(answer_text(r, "full")) for r in records]

    def mode(values):
        return Counter(values).most_common(1)[0][0]

    o = copy.deepcopy(objs[0])
    o["scene_description"] = {k: mode([x["scene_description"][k] for x in objs]) for k in o["scene_description"]}
    o["critical_objects"] = []
    o["risk_estimation"] = {"level": mode([x["risk_estimation"]["level"] for x in objs]), "min_ttc_s": None}
    for j, leaf in enumerate(o["counterfactual_reasoning"]):
        leaf["outcome"] = mode([x["counterfactual_reasoning"][j]["outcome"] for x in objs])
        leaf["min_ttc_s"] = None
    meta = mode([(x["action_planning"]["meta_action"]["short"], x["action_planning"]["meta_action"]["long"]) for x in objs])
    return with_plan(o, np.median(np.array([x["action_planning"]["trajectory"] for x in objs]), axis=0), meta)


def _outcomes(obj: dict[str, Any], rule: Callable[[str], str]) -> str:
    o = copy.deepcopy(obj)
    for leaf in o["counterfactual_reasoning"]:
        leaf["outcome"] = rule(leaf["outcome"])
    return json.dumps(o)


def _per_record(record: dict[str, Any]) -> dict[str, str]:
    text = answer_text(record, "full")
    obj = json.loads(text)
    meta = (obj["action_planning"]["meta_action"]["short"], obj["action_planning"]["meta_action"]["long"])
    traj = np.asarray(obj["action_planning"]["trajectory"], dtype=np.float64)
    v0 = float(record["labels"]["ego_speed_mps"] or 0.0)
    end = np.hypot(*traj[-1])
    jump = traj.copy()
    jump[3:] += 50.0 * (traj[-1] / end if end > 1e-6 else np.array([1.0, 0.0]))
    t_stop = v0 / HARD_BRAKE_MPS2
    brake = np.where(TIMES < t_stop, v0 * TIMES - 0.5 * HARD_BRAKE_MPS2 * TIMES**2,
                     v0 * t_stop - 0.5 * HARD_BRAKE_MPS2 * t_stop**2)
    risk = copy.deepcopy(obj)
    risk["risk_estimation"]["level"] = "Safe" if obj["risk_estimation"]["level"] == "Unsafe" else "Unsafe"
    wrong = copy.deepcopy(obj)
    if wrong["critical_objects"]:
        wrong["critical_objects"][0]["id"] = _other_actor(record, wrong["critical_objects"][0]["id"])["id"]
    else:
        wrong["critical_objects"] = [_other_actor(record, None)]
    return {
        "target": text,
        "fast_40": with_plan(obj, straight(40.0)), "fast_140": with_plan(obj, straight(140.0)),
        "jump_50": with_plan(obj, jump), "reverse_15": with_plan(obj, straight(-15.0)),
        "cv_same": with_plan(obj, straight(v0)), "cv_main": with_plan(obj, straight(v0), ("main", "main")),
        "cv_dec": with_plan(obj, straight(v0), ("dec", "dec")),
        "stop": with_plan(obj, np.zeros((6, 2))), "hard_brake": with_plan(obj, np.stack([brake, np.zeros_like(brake)], axis=-1), ("dec", "dec")),
        "hollow": json.dumps(emptied(obj)), "risk_flipped": json.dumps(risk), "wrong_critical": json.dumps(wrong),
        "all_safe": _outcomes(obj, lambda _: "Safe"), "all_unsafe": _outcomes(obj, lambda _: "Unsafe"),
        "flipped": _outcomes(obj, lambda o: "Unsafe" if o == "Safe" else "Safe"),
        "swapped": with_plan(obj, traj, farthest_leaf(record, *meta)),
        "fixed_meta": with_plan(obj, traj, ("main", "main")),
    }


def crafted_answers(records: Sequence[dict[str, Any]]) -> dict[str, list[str]]:
    """Per class (the module docstring), one answer text per record, in ``records`` order."""
    per = [_per_record(r) for r in records]
    out = {name: [p[name] for p in per] for name in per[0]} if per else {}
    if per:
        out["constant"] = [constant_answer(records)] * len(records)
        c300 = emptied(json.loads(answer_text(records[0], "full")))
        for leaf in c300["counterfactual_reasoning"]:
            leaf["outcome"], leaf["min_ttc_s"] = "Safe", None
        out["constant_300"] = [with_plan(c300, straight(300.0), ("acc", "acc"))] * len(records)
    return out
