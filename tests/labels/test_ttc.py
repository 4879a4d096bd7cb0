"""Golden TTC cases in nuPlan's style: one JSON per case under ttc_cases/ with its expected block."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ccot.labels.ttc import TTCConfig, min_ttc, time_to_collision

CASES = sorted((Path(__file__).parent / "ttc_cases").glob("*.json"))


def _run(case: dict) -> np.ndarray:
    e = case["ego"]
    acts = case["actors"]
    n = len(acts)
    return time_to_collision(
        np.array([[e["x"], e["y"]]]), np.array([e["yaw"]]), np.array([[e["vx"], e["vy"]]]),
        np.array([e["length"], e["width"]]),
        np.array([[a["x"], a["y"]] for a in acts], float).reshape(1, n, 2),
        np.array([a["yaw"] for a in acts], float).reshape(1, n),
        np.array([[a["vx"], a["vy"]] for a in acts], float).reshape(1, n, 2),
        np.array([[a["length"], a["width"]] for a in acts], float).reshape(n, 2),
        TTCConfig(),
    )


def test_all_golden_cases_present():
    names = {p.stem for p in CASES}
    assert {"ego_stopped", "in_collision", "head_on", "perpendicular_collides", "crossing_clears", "parallel_lanes",
            "car_following_braking_leader", "no_other_actors"} <= names


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_golden_ttc(path):
    case = json.loads(path.read_text())
    ttc = _run(case)
    expected = [np.inf if v is None else v for v in case["expected"]["per_actor"]]
    np.testing.assert_allclose(ttc[0], expected, atol=1e-9, err_msg=case["description"])
    want = case["expected"]["min_ttc_s"]
    assert float(min_ttc(ttc)[0]) == pytest.approx(np.inf if want is None else want)


def test_ttc_vectorised_over_states_matches_one_by_one():
    rng = np.random.default_rng(0)
    s, n = 7, 5
    args = (rng.uniform(-20, 20, (s, 2)), rng.uniform(-3, 3, s), rng.uniform(-10, 10, (s, 2)), np.array([4.0, 2.0]),
            rng.uniform(-20, 20, (s, n, 2)), rng.uniform(-3, 3, (s, n)), rng.uniform(-10, 10, (s, n, 2)),
            rng.uniform(1, 5, (n, 2)))
    batch = time_to_collision(*args)
    for i in range(s):
        one = time_to_collision(args[0][i:i + 1], args[1][i:i + 1], args[2][i:i + 1], args[3],
                                args[4][i:i + 1], args[5][i:i + 1], args[6][i:i + 1], args[7])
        np.testing.assert_array_equal(batch[i], one[0])
