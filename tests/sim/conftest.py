"""Fixtures of the simulator tests: one small simulated root shared by the session."""

from __future__ import annotations

import pytest

from ccot.sim import SimConfig, simulate

SMALL = dict(image_width=64, image_height=36, jpeg_quality=80)


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory):
    """5 scenario folders (3 pairs, the last one without its normal twin), all five agents (the default)."""
    root = tmp_path_factory.mktemp("sim") / "root"
    scenarios = simulate(root, num_scenarios=5, seed=11, cfg=SimConfig(**SMALL), progress=False)
    return root, scenarios
