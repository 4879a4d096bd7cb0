"""The infrastructure view: read like any agent, refused (clearly) as a source of driving windows."""

from __future__ import annotations

import numpy as np
import pytest

from ccot.cli import main
from ccot.config import ConfigError
from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario
from ccot.data.scan import ScanReport, iter_scenarios, scan_dataset


def test_loader_reads_the_infrastructure_view(five_agent_root):
    root, scenarios = five_agent_root
    refs = discover_scenarios(root, "infrastructure")
    assert {r.key for r in refs} == {s.key for s in scenarios}
    for ref, truth in zip(sorted(refs, key=lambda r: r.key), sorted(scenarios, key=lambda s: s.key), strict=True):
        sc = load_scenario(ref, LoaderConfig(agent="infrastructure"))
        view = truth.agents["infrastructure"]
        assert sc.is_fixed_rig and sc.agent == "infrastructure"
        np.testing.assert_allclose(sc.ego.xyz, view.ego.xyz, atol=1e-9)
        assert np.all(sc.ego.size == 0.0)  # no self row: the rig has no box
        np.testing.assert_array_equal(sc.calibration.lidar_to_ego, np.broadcast_to(np.eye(4), (sc.num_frames, 4, 4)))
        assert np.array_equal(sc.actors.ids, view.actors.ids)
        np.testing.assert_allclose(sc.actors.xyz[view.actors.present], view.actors.xyz[view.actors.present], atol=0.01)


def test_iter_scenarios_refuses_the_rig_for_windows_before_reading(five_agent_root):
    root, _ = five_agent_root
    refs = discover_scenarios(root, "infrastructure")
    report = ScanReport(root)
    with pytest.raises(ConfigError, match=r"agent 'infrastructure' is the fixed sensor rig at the junction: it has no "
                                          r"ego motion, so it yields no driving windows; use vehicle agents"):
        iter_scenarios(refs, LoaderConfig(agent="infrastructure"), report, progress=False)
    assert report.total == 0


def test_ccot_build_with_the_infrastructure_agent_fails_clearly(five_agent_root, tmp_path):
    root, _ = five_agent_root
    out = tmp_path / "built"
    with pytest.raises(ConfigError, match="no ego motion, so it yields no driving windows"):
        main(["build", f"data_root={root}", f"dataset={out}", "agents=[infrastructure]", "progress=false"])
    assert not out.exists() or not any(out.iterdir())


def test_ccot_scan_reads_the_infrastructure_view_and_says_what_it_is(five_agent_root, capsys):
    root, scenarios = five_agent_root
    assert main(["scan", f"data_root={root}", "loader.agent=infrastructure", "progress=false"]) == 0
    out = capsys.readouterr().out
    assert f"loaded            {len(scenarios)}" in out and "skipped (broken)  0" in out
    assert "infrastructure is the fixed sensor rig at the junction: it has no ego motion" in out
    assert scan_dataset(root, progress=False).agents == ["ego_vehicle"]
