"""Who crashes: the expert in every accident scene (by construction), the oracle not where the crash is avoidable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ccot.closedloop.config import ClosedLoopConfig
from ccot.closedloop.metrics import episode_metrics
from ccot.closedloop.policies import BaselinePolicy, ExpertReplay, Policy
from ccot.closedloop.runner import oracle_labeller, run_batch
from ccot.closedloop.scenarios import load_specs, specs_from_plan
from ccot.geometry import project_onto_paths
from ccot.sim import SimConfig, plan_pair
from tests.closedloop.conftest import cl_config
from tests.closedloop.scenes import crossing_scene


def _run(specs, policy, *overrides):
    cfg = ClosedLoopConfig.from_cfg(cl_config("render.enabled=false", *overrides))
    traces, _ = run_batch(specs, policy, cfg, oracle_labeller(cfg), None)
    return [episode_metrics(t, cfg.metrics) for t in traces], traces


@pytest.mark.parametrize("agents", ["reactive", "log_replay"])
def test_expert_collides_in_every_accident_scene_and_in_no_normal_one(sim_root, agents):
    root, written = sim_root
    cfg = ClosedLoopConfig.from_cfg(cl_config(f"data_root={root}"))
    specs = load_specs(root, cfg.scenarios, cfg.sim)
    # and a few more pairs of another seed, planned in memory
    sim = SimConfig(seed=4, num_scenarios=6)
    specs += [s for i in range(3) for s in specs_from_plan(plan_pair(sim, i), sim)]
    rows, traces = _run(specs, ExpertReplay(), f"agents={agents}")
    assert sum(s.is_accident for s in specs) == 5 and sum(not s.is_accident for s in specs) == 5
    for spec, row, trace in zip(specs, rows, traces, strict=True):
        if spec.is_accident:
            # the recording stops at the impact: the replayed expert hits its partner exactly there
            assert row["collision"] and row["collision_actor_role"] == "other", spec.key
            assert trace.collision.frame == spec.recorded_frames - 1
            assert row["ncap_score"] == 0.0 and row["impact_speed_mps"] == row["expert_impact_speed_mps"] > 0
            assert row["min_ttc_s"] == 0.0
        else:
            assert not row["collision"] and row["ncap_score"] == 5.0, spec.key
            assert row["progress"] == pytest.approx(1.0, abs=1e-3)
        assert row["replans"] == 0 and row["unparseable"] == 0


def test_oracle_avoids_a_crash_built_to_be_avoidable():
    plan, sim = crossing_scene()
    specs = specs_from_plan(plan, sim, twins=("accident",))
    (expert,), _ = _run(specs, ExpertReplay())
    (cv,), _ = _run(specs, BaselinePolicy("constant_velocity"))
    (oracle,), (trace,) = _run(specs, BaselinePolicy("oracle"))
    assert expert["collision"] and cv["collision"] and cv["collision_actor_role"] == "other"
    assert not oracle["collision"] and oracle["ncap_score"] == 5.0
    # it yields and drives on (not a stop in front of the junction), and it stays on its route
    assert 0.5 < oracle["progress"] < 1.0
    assert oracle["driven_duration_s"] == oracle["planned_duration_s"]
    _, lat, _ = project_onto_paths(trace.ego_xy[None], trace.route_xy[None])
    assert np.abs(lat).max() < 0.3
    assert oracle["unparseable"] == 0 and oracle["replans"] == len(trace.plans)


class StopNow(Policy):
    """Plans a stop where the ego stands, at every step."""

    name = "stop"

    def answer(self, records):
        return [json.dumps({"action_planning": {"trajectory": [[0.0, 0.0]] * 6}}) for _ in records]


def test_followers_react_only_with_reactive_agents():
    plan, sim = crossing_scene(t_conflict=8.0)
    specs = specs_from_plan(plan, sim, twins=("accident",))
    (replayed,), _ = _run(specs, StopNow(), "agents=log_replay")
    (reactive,), (trace,) = _run(specs, StopNow(), "agents=reactive")
    # the follower replaying its script runs into the braking ego: a rear hit, not the ego's fault
    assert replayed["collision"] and replayed["collision_actor_role"] == "ego_behind"
    assert replayed["collision_type"] == "active_rear" and replayed["at_fault"] is False
    assert 0 < replayed["ncap_score"] < 5
    # the same follower under IDM stops behind it
    assert not reactive["collision"] and reactive["reactive_actor_ids"] == [1003]
    follower = trace.actor_ids.tolist().index(1003)
    gap = np.hypot(*(trace.actor_xy[follower, -1] - trace.ego_xy[-1])) - 4.6
    assert gap > 0.5 and trace.ego_speed[-1] < 0.05 and np.abs(trace.actor_velocity[follower, -1]).max() < 0.2
    # a stopped ego is not judged by TTC, and a hard stop breaks the comfort bounds
    assert not reactive["comfortable"] and reactive["comfort_violation_steps"]["lon_accel"] > 0
