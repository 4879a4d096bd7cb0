"""Whole runs through the CLI: garbage answers, the tiny model, identical files, resuming, refusals."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from ccot.cli import main
from ccot.closedloop.config import ClosedLoopConfig
from ccot.closedloop.policies import BaselinePolicy
from ccot.closedloop.runner import ClosedLoopOutputError, run_closed_loop
from ccot.config import ConfigError, to_container
from ccot.constants import TINY_MAX_PIXELS, TINY_MIN_PIXELS
from tests.closedloop import policies_for_tests as garbage_policy
from tests.closedloop.conftest import cl_config


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "per_scenario.jsonl").read_text().splitlines()]


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()
            and p.name != "closed_loop.log"}


def test_garbage_answers_are_counted_and_never_crash_the_run(sim_root, tmp_path):
    root, _ = sim_root
    out = tmp_path / "garbage"
    assert main(["closed-loop", f"data_root={root}", "policy=custom",
                 "custom_policy=tests.closedloop.policies_for_tests:garbage", f"out_dir={out}", "render.enabled=false",
                 "progress=false"]) == 0
    rows = _rows(out)
    assert len(rows) == 4
    for row in rows:
        expected = sum(garbage_policy.answer_for(j) is not garbage_policy.GOOD for j in range(row["replans"]))
        assert row["replans"] >= 4 and row["unparseable"] == expected > 0
        trace = json.loads((out / "episodes" / row["scenario_type"] / f"{row['name']}.json").read_text())["trace"]
        plans = trace["plans"]
        assert [p["status"] for p in plans] == ["ok" if garbage_policy.answer_for(j) is garbage_policy.GOOD
                                               else "unparseable" for j in range(len(plans))]
        for prev, cur in zip(plans, plans[1:], strict=False):
            if cur["status"] == "unparseable":  # the plan in force is the previous one, unchanged
                assert cur["waypoints_world"] == prev["waypoints_world"]
        first = np.array(plans[0]["waypoints_world"])  # before any drivable answer: straight ahead at the speed
        assert np.allclose(np.diff(first, axis=0), np.diff(first, axis=0)[0], atol=2e-3)
        assert any("beyond max_plan_extent_m" in r or "no JSON" in r for r in row["unparseable_reasons"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["groups"]["all"]["unparseable"] == sum(r["unparseable"] for r in rows)
    assert summary["protocol"]["policy"]["function"] == "tests.closedloop.policies_for_tests:garbage"


def test_tiny_model_drives_one_short_scenario_end_to_end(sim_root, tiny_model, tmp_path):
    root, written = sim_root
    short = min((s for s in written if s.is_accident), key=lambda s: len(s.frames))
    out = tmp_path / "tiny"
    assert main(["closed-loop", f"data_root={root}", "policy=model", f"model.model_path={tiny_model}",
                 "model.max_new_tokens=16", "episode.accident_extra_s=0.0", f"model.min_pixels={TINY_MIN_PIXELS}", f"model.max_pixels={TINY_MAX_PIXELS}",
                 f"scenarios.keys=[{short.key}]", f"out_dir={out}", "progress=false"]) == 0
    (row,) = _rows(out)
    gens = [json.loads(line) for line in (out / "generations.jsonl").read_text().splitlines()]
    assert row["replans"] == len(gens) >= 2 and 0 <= row["unparseable"] <= row["replans"]
    assert [g["id"].rsplit("/", 1)[1] for g in gens] == [f"{16 + 5 * j:03d}" for j in range(len(gens))]
    # the cameras were rendered at every frame a window showed: t-1.5 ... t every 0.5 s, three cameras
    images = sorted(p.name for p in (out / "images").rglob("*.jpg"))
    shown = {f"{f:03d}" for f in range(1, 16 + 5 * len(gens), 5)}
    assert {n.split("_")[0] for n in images} == shown and len(images) == 3 * len(shown)
    assert (out / "animations" / f"{short.scenario_type}__{short.name}.gif").is_file()
    stamp = json.loads((out / "generations.jsonl.stamp.json").read_text())  # as ccot eval stamps its generations
    assert stamp["settings"]["max_new_tokens"] == 16 and stamp["weights"]["model"] == str(tiny_model)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"]["policy"]["backend"] == "hf" and summary["groups"]["accident"]["n"] == 1


def test_two_identical_runs_give_identical_files(sim_root, tmp_path):
    root, _ = sim_root
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert main(["closed-loop", f"data_root={root}", "policy=oracle", f"out_dir={out}", "progress=false",
                     "batch_scenarios=3"]) == 0
    a, b = (_files(o) for o in outs)
    assert a.keys() == b.keys() and any(k.endswith(".gif") for k in a) and any(k.endswith(".jpg") for k in a)
    assert [k for k in a if a[k] != b[k]] == []
    assert (outs[0] / "closed_loop.log").is_file()


class _Interrupt(BaselinePolicy):
    """The oracle, interrupted (an exception) when it meets a given scenario."""

    def __init__(self, stop_at: str):
        super().__init__("oracle")
        self.stop_at = stop_at

    def answer(self, records):
        if any(r["scenario_type"] + "/" + r["scenario"] == self.stop_at for r in records):
            raise KeyboardInterrupt("interrupted")
        return super().answer(records)


def test_an_interrupted_run_resumes_at_the_next_unfinished_batch(sim_root, tmp_path):
    root, _ = sim_root
    args = [f"data_root={root}", "policy=oracle", "progress=false", "batch_scenarios=2", "render.enabled=false"]
    full = tmp_path / "full"
    assert main(["closed-loop", f"out_dir={full}", *args]) == 0
    part = tmp_path / "part"
    cfg = cl_config(f"out_dir={part}", *args)
    c = ClosedLoopConfig.from_cfg(cfg)
    keys = [r["scenario"] for r in _rows(full)]
    with pytest.raises(KeyboardInterrupt):
        run_closed_loop(c, resolved=to_container(cfg), policy=_Interrupt(keys[2]))
    finished = sorted((part / "episodes").rglob("*.json"))
    assert len(finished) == 2 and not (part / "summary.json").exists()
    stamps = {p: p.stat().st_mtime_ns for p in finished}
    os.utime(finished[0], ns=(1, 1))  # a resumed run must not rewrite a finished batch
    stamps[finished[0]] = 1
    assert main(["closed-loop", f"out_dir={part}", *args]) == 0
    assert {p: p.stat().st_mtime_ns for p in finished} == stamps
    assert _files(full) == _files(part)
    assert "resuming: 1 to go" in (part / "closed_loop.log").read_text()


def test_another_config_in_the_same_folder_is_refused_unless_overwrite(sim_root, tmp_path):
    root, _ = sim_root
    out = tmp_path / "o"
    base = [f"data_root={root}", f"out_dir={out}", "progress=false", "render.enabled=false", "animation.enabled=false",
            "scenarios.limit=1"]
    assert main(["closed-loop", "policy=expert", *base]) == 0
    with pytest.raises(ClosedLoopOutputError, match="another config"):
        main(["closed-loop", "policy=constant_velocity", *base])
    (out / "mine.txt").write_text("keep me")
    assert main(["closed-loop", "policy=constant_velocity", "overwrite=true", *base]) == 0
    assert json.loads((out / "summary.json").read_text())["policy"] == "constant_velocity"
    assert (out / "mine.txt").read_text() == "keep me"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x").write_text("x")
    with pytest.raises(ClosedLoopOutputError, match="not empty"):
        main(["closed-loop", "policy=expert", *base[:1], f"out_dir={foreign}", *base[2:]])


@pytest.mark.parametrize("override, message", [
    ("render.enabled=no", "render.enabled"),
    ("agents=replay", "agents"),
    ("episode.replan_period_s=1.0", None),  # fine: whole 0.1 s steps
    ("episode.replan_period_s=0.25", r"episode.replan_period_s=0.25: the duration=0.25 s is not a whole number"),
    ("policy=model", "model.model_path"),
    ("policy=custom", "custom_policy"),
])
def test_config_errors_name_the_key(override, message):
    cfg = cl_config(override)
    if message is None:
        ClosedLoopConfig.from_cfg(cfg)
        return
    with pytest.raises(ConfigError, match=message):
        ClosedLoopConfig.from_cfg(cfg)


def test_a_model_needs_the_cameras_and_a_root_needs_its_manifest(tmp_path):
    with pytest.raises(ConfigError, match="render.enabled=false"):
        ClosedLoopConfig.from_cfg(cl_config("policy=model", "model.adapter=x", "render.enabled=false"))
    with pytest.raises(ConfigError, match="data_root=..."):
        main(["closed-loop", "policy=expert", f"out_dir={tmp_path / 'o'}"])
    with pytest.raises(FileNotFoundError, match="sim_manifest.json"):
        main(["closed-loop", "policy=expert", f"data_root={tmp_path}", f"out_dir={tmp_path / 'o'}"])


def test_a_root_simulated_with_unrecorded_settings_is_refused(sim_root):
    from ccot.closedloop.scenarios import load_specs

    root, _ = sim_root
    c = ClosedLoopConfig.from_cfg(cl_config(f"data_root={root}", "+sim.traffic.speed_max_mps=9.0"))
    with pytest.raises(ValueError, match=r"\+sim.KEY=VALUE"):
        load_specs(root, c.scenarios, c.sim)


def test_the_vllm_backend_without_vllm_says_what_to_install(tmp_path):
    from ccot.closedloop.policies import make_policy
    from ccot.extras import installed

    if installed("vllm"):
        pytest.skip("vLLM is installed here")
    c = ClosedLoopConfig.from_cfg(cl_config("policy=model", "model.model_path=x", "model.backend=vllm"))
    from ccot.config import ConfigError

    with pytest.raises(ConfigError, match=r"model.backend=vllm needs vllm.*pip install 'ccot\[vllm\]'"):
        make_policy(c, tmp_path)
