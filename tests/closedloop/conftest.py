"""Fixtures of the closed-loop tests: one small simulated root (2 accident/normal pairs, ego view, 64x36)."""

from __future__ import annotations

import pytest

from ccot.config import compose
from ccot.sim import SimConfig, simulate


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory):
    """A `ccot simulate` root with 4 scenario folders (seed 7), and its ground truth."""
    root = tmp_path_factory.mktemp("closed_loop_sim") / "sim"
    scenarios = simulate(root, num_scenarios=4, seed=7, cfg=SimConfig(image_width=64, image_height=36, agents=("ego_vehicle",)),
                         progress=False)
    return root, scenarios


def cl_config(*overrides: str):
    """The composed closed_loop config with overrides (data_root/out_dir/policy default to placeholders)."""
    base = {"data_root": "unused", "out_dir": "unused", "policy": "oracle"}
    keys = {o.split("=", 1)[0] for o in overrides}
    return compose("closed_loop", [f"{k}={v}" for k, v in base.items() if k not in keys] + list(overrides))
