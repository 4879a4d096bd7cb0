"""Simulated followers drive like people: IDM behind their leader, never a replay of its profile."""

from __future__ import annotations

import numpy as np
import pytest

from ccot.idm import IDMParams
from ccot.sim import SimConfig, plan_pair


@pytest.mark.parametrize("index", range(6))
def test_followers_keep_an_idm_gap_and_react_to_their_leader(index):
    plan = plan_pair(SimConfig(seed=3), index)
    p = IDMParams()
    for twin in ("accident", "normal"):
        w = plan.world(twin)
        for lead_role, role in (("ego", "ego_behind"), ("other", "other_behind")):
            lead, me = w.index(lead_role), w.index(role)
            follower = plan.actors[me].trajectory[twin]
            leader = plan.actors[lead].trajectory[twin]
            t = np.arange(w.yaw.shape[1]) * 0.1
            gap = leader.state(t)["s"] - follower.state(t)["s"] - (w.sizes[lead, 0] + w.sizes[me, 0]) / 2
            assert gap.min() > 0.5 * p.min_gap_m, (twin, role)  # bumper to bumper along the shared path
            v = w.speed[me]
            assert np.all(v >= 0) and np.all(np.abs(np.diff(v)) / 0.1 <= p.max_brake_mps2 + 1e-6)
        if twin == "normal":
            # The other vehicle stops and waits for the ego: its follower slows down behind it (to a
            # stop when the wait is long enough) instead of replaying its profile a second later.
            other, behind = w.index("other"), w.index("other_behind")
            stopped = np.flatnonzero(w.speed[other] < 0.05)
            if stopped.size:
                v_behind = w.speed[behind][stopped[0]: stopped[-1] + 1]
                assert v_behind[-1] < max(v_behind[0], 0.05) and v_behind.min() < 0.5 * w.speed[behind].max()
