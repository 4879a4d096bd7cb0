"""A small simulated DeepAccident root and its default build, shared by the labeller tests."""

from __future__ import annotations

import pytest

from ccot.config import compose
from ccot.labels.build import build_dataset
from ccot.sim import SimConfig, simulate


@pytest.fixture(scope="session")
def sim_build(tmp_path_factory):
    """(root, out_dir, manifest): 8 simulated scenario folders (4 accident/normal pairs) built with the defaults."""
    base = tmp_path_factory.mktemp("labels_sim")
    root, out = base / "sim", base / "dataset"
    simulate(root, num_scenarios=8, seed=21, cfg=SimConfig(image_width=64, image_height=36, agents=("ego_vehicle",)),
             progress=False)
    manifest = build_dataset(compose("build", [f"data_root={root}", f"out_dir={out}", "progress=false"]))
    return root, out, manifest
