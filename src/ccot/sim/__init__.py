"""DeepAccident-format simulator: scenarios written exactly as the real dataset lays them out.

Stage contract: (seed, :class:`SimConfig`) -> a DeepAccident root on disk (flat layout) plus the
ground truth of every scenario (:class:`SimulatedScenario`, ccot's right-handed world frame).
"""

from ccot.sim.api import assign_splits, simulate
from ccot.sim.config import TRAJECTORY_CLASSES, SimConfig
from ccot.sim.scenario import PairPlan, WorldTracks, plan_pair
from ccot.sim.truth import SimActors, SimAgentView, SimEgo, SimMeta, SimulatedScenario

__all__ = [
    "TRAJECTORY_CLASSES",
    "PairPlan",
    "SimActors",
    "SimAgentView",
    "SimConfig",
    "SimEgo",
    "SimMeta",
    "SimulatedScenario",
    "WorldTracks",
    "assign_splits",
    "plan_pair",
    "simulate",
]
