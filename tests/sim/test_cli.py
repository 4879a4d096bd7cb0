"""``ccot simulate`` and its config."""

from __future__ import annotations

import pytest

from ccot.cli import main
from ccot.config import ConfigError, compose
from ccot.sim import SimConfig, assign_splits


def test_config_composes_and_builds():
    cfg = compose("simulate", ["num_scenarios=3", "image.width=1600", "image.height=900", "traffic.parked_props=2"])
    sim = SimConfig.from_cfg(cfg)
    assert (sim.num_scenarios, sim.image_width, sim.image_height, sim.parked_props) == (3, 1600, 900, 2)
    assert sim.num_pairs == 2
    assert SimConfig.from_cfg(compose("simulate")) == SimConfig()  # the yaml and the dataclass agree


@pytest.mark.parametrize("override, message", [
    ("num_scenarios=0", r"num_scenarios=0: Input should be greater than 0"),
    ("num_scenarios=six", r"num_scenarios='six': Input should be a valid integer"),
    ("overwrite=no", r"overwrite='no': Input should be a valid boolean"),
    ("progress=1", r"progress=1: Input should be a valid boolean"),
    ("num_workers=0", r"num_workers=0: Input should be greater than or equal to 1"),
    ("+bogus=1", r"bogus=1: Extra inputs are not permitted"),
    ("+image.depth=3", r"image.depth=3: Extra inputs are not permitted"),
    ("image.width=wide", r"image.width='wide': Input should be a valid integer"),
    ("traffic.speed_min_mps=fast", r"traffic.speed_min_mps='fast': (Value error, )?expected a number, got str"),
    ("sensors.infrastructure_height_m=-1", r"sensors.infrastructure_height_m=-1: Input should be greater than 0"),
    ("agents=[bus]", r"agents.0='bus': Input should be 'ego_vehicle', 'other_vehicle'"),
    ("agents=[other_vehicle]", "must include ego_vehicle"),
    ("agents=[ego_vehicle,ego_vehicle]", "each once"),
    ("frames.accident_min=120", "accident frames"),
])
def test_bad_config_is_refused(override, message):
    with pytest.raises(ConfigError, match=message):
        SimConfig.from_cfg(compose("simulate", [override]))


def test_cli_refuses_overwrite_no_before_touching_the_folder(tmp_path):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="overwrite='no'"):
        main(["simulate", f"out_dir={out}", "num_scenarios=1", "overwrite=no"])
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_all_five_agents_by_default():
    assert SimConfig().agents == ("ego_vehicle", "other_vehicle", "ego_vehicle_behind", "other_vehicle_behind",
                                  "infrastructure")


def test_cli_writes_and_refuses_a_non_empty_dir(tmp_path, capsys):
    out = tmp_path / "sim"
    args = ["simulate", f"out_dir={out}", "num_scenarios=1", "seed=2", "image.width=32", "image.height=18",
            "progress=false", "agents=[ego_vehicle]"]
    assert main(args) == 0
    assert "wrote 1 scenario folders" in capsys.readouterr().out
    assert (out / "train.txt").read_text().count("\n") == 1
    with pytest.raises(FileExistsError, match="overwrite=true"):
        main(args)
    (out / "notes.md").write_text("keep me")
    assert main([*args, "overwrite=true", "num_scenarios=2"]) == 0
    assert (out / "notes.md").read_text() == "keep me"
    assert sum(1 for _ in out.glob("type1_*/meta/*.txt")) == 2


@pytest.mark.parametrize("pairs, counts", [(1, (1, 0, 0)), (2, (1, 1, 0)), (3, (1, 1, 1)), (10, (6, 2, 2)),
                                           (20, (14, 3, 3))])
def test_split_counts(pairs, counts):
    splits = assign_splits(pairs, seed=0)
    assert (splits.count("train"), splits.count("val"), splits.count("test")) == counts
    assert assign_splits(pairs, seed=0) == splits
