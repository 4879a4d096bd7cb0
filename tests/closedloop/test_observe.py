"""What a policy receives: a dataset record of the current closed-loop state, cameras rendered on the fly."""

from __future__ import annotations

import numpy as np

from ccot.closedloop.config import ClosedLoopConfig
from ccot.closedloop.observe import Observer
from ccot.closedloop.runner import oracle_labeller
from ccot.closedloop.scenarios import load_specs
from ccot.closedloop.world import World
from ccot.labels.inputs import record_window_input
from ccot.labels.prompt import image_paths
from tests.closedloop.conftest import cl_config


def _world(root, tmp_path, *overrides):
    cfg = ClosedLoopConfig.from_cfg(cl_config(f"data_root={root}", *overrides))
    lab = oracle_labeller(cfg)
    specs = load_specs(root, cfg.scenarios, cfg.sim)[:2]
    world = World(specs, cfg, lab, replay_ego=False)
    return world, Observer(world, cfg, lab, tmp_path), specs


def test_the_first_record_is_the_recording_and_its_images_are_the_simulators(sim_root, tmp_path):
    root, written = sim_root
    world, observer, specs = _world(root, tmp_path)
    rows = world.rows()
    (model_rec, _), (labelled, _) = observer.records(rows, with_labels=False), observer.records(rows, with_labels=True)
    assert model_rec["id"] == labelled["id"] == f"{specs[0].key}/ego_vehicle/016"
    # the model's record holds no future: no target, no labels beyond the prompt's parameters
    assert "target" not in model_rec and set(model_rec["labels"]) == {"prompt_params"}
    assert [m["role"] for m in model_rec["messages"]] == ["system", "user"]
    assert model_rec["inputs"] == labelled["inputs"]
    window = record_window_input(model_rec)
    truth = next(s for s in written if s.key == specs[0].key)
    ego = truth.agents["ego_vehicle"].ego
    assert np.allclose(window.ego_speed, ego.speed[:16], atol=1e-4) and window.ego_xy.shape == (16, 2)
    assert np.allclose(window.ego_xy[-1], 0.0)
    images = image_paths(model_rec["messages"])
    assert len(images) == 12 and images == [i["path"] for i in model_rec["inputs"]["images"]]
    for path in images:  # before the policy drives, the rendered cameras are the recording's files, byte for byte
        name = path.rsplit("/", 1)[1]
        frame, cam = name[:3], name[4:-4]
        recorded = truth.type_dir / "ego_vehicle" / cam / truth.name / f"{truth.name}_{frame}.jpg"
        assert open(path, "rb").read() == recorded.read_bytes()
    # the labelled record judges the ego's recorded future exactly as ccot build does
    assert labelled["labels"]["future_steps_recorded"] == 30 and len(labelled["labels"]["leaves"]) == 9


def test_without_rendering_the_records_carry_no_images(sim_root, tmp_path):
    root, _ = sim_root
    world, observer, _ = _world(root, tmp_path, "render.enabled=false")
    rec = observer.records(world.rows(), with_labels=True)[0]
    assert rec["inputs"]["images"] == [] and image_paths(rec["messages"]) == []
    assert not (tmp_path / "images").exists()


def test_the_expert_continuation_follows_the_route_from_where_the_ego_is(sim_root, tmp_path):
    root, _ = sim_root
    world, observer, _ = _world(root, tmp_path)
    world.e_xy[0, world.k] += np.array([0.0, 0.4])  # a little off the route
    sc = observer.scenario(0, with_future=True)
    k = world.k
    fut = sc.ego.xyz[k + 1 : k + 31, :2]
    step = np.hypot(*np.diff(np.vstack([world.script_e_xy[0, k], world.script_e_xy[0, k + 1 : k + 31]]), axis=0).T)
    got = np.hypot(*np.diff(np.vstack([sc.ego.xyz[k, :2], fut]), axis=0).T)
    assert np.allclose(got[1:], step[1:], atol=0.02)  # the script's own progress, step by step
    assert sc.ego.xyz.shape[0] > k + 31  # then the route ahead, for the leaves to run along
