"""Windows, the history-only prompt boundary, future extension, and the five-stage target."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ccot.labels.inputs import CameraImage, WindowInput
from ccot.labels.labeller import LabellerConfig, label_window, relative_position
from ccot.labels.prompt import build_messages, messages_for_variant
from ccot.labels.schema import CCoTTarget, target_for_variant, target_to_json
from ccot.labels.windows import WindowConfig, analysis_frames, future_states, history_of, window_input
from tests.labels.synth import labeller_config, make_scenario, straight


def _scene(t_count=80, accident=False):
    ego = straight((0.0, 0.0), (8.0, 0.0), t_count)
    lead = {"id": 11, "xy": straight((30.0, 0.0), (8.0, 0.0), t_count), "yaw": np.zeros(t_count), "size": (4.6, 1.9, 1.5)}
    side = {"id": 12, "xy": straight((20.0, 3.5), (6.0, 0.0), t_count), "yaw": np.zeros(t_count), "size": (4.6, 1.9, 1.5)}
    far = {"id": 13, "xy": straight((0.0, 80.0), (0.0, 0.0), t_count), "yaw": np.zeros(t_count), "size": (4.6, 1.9, 1.5)}
    return make_scenario(ego, np.zeros(t_count), [lead, side, far], accident=accident)


def test_normal_windows_move_forward_from_the_stable_segment():
    frames, skipped = analysis_frames(_scene(80), WindowConfig())
    assert frames == [35, 45, 55, 65, 75] and not skipped


def test_accident_windows_move_backward_from_before_the_impact():
    sc = _scene(60, accident=True)
    frames, skipped = analysis_frames(sc, WindowConfig())
    assert frames == [34, 44, 54]  # last index 59, minus 0.5 s, then 1 s strides back
    short = _scene(30, accident=True)
    frames, skipped = analysis_frames(short, WindowConfig())
    assert frames == [24] and skipped == {"insufficient history": 2}


def test_future_past_the_recording_is_extended_and_counted():
    sc = _scene(60, accident=True)
    fut = future_states(sc, 54, WindowConfig())
    assert fut.ego_recorded_steps == 5  # frames 55..59 recorded, 25 extended
    np.testing.assert_allclose(fut.ego_xy[-1], sc.ego.xyz[59, :2] + [8.0 * 2.5, 0.0], atol=1e-9)
    assert fut.actor_extrapolated[:, :6].sum() == 0 and fut.actor_extrapolated[:, 6:].all()
    np.testing.assert_allclose(fut.actor_xy[0, -1], sc.actors.xyz[0, 59, :2] + [8.0 * 2.5, 0.0], atol=1e-9)
    _, labels = label_window(sc, 54, LabellerConfig())
    assert (labels["future_steps_recorded"], labels["future_steps_extrapolated"]) == (5, 25)
    assert labels["actors_future"][0]["extrapolated"] == [False, True, True, True, True, True]


def test_prompt_never_sees_the_future():
    sc = _scene(80)
    cfg = WindowConfig()
    before = build_messages(window_input(history_of(sc, 35), cfg), LabellerConfig().prompt_params())
    # Rewrite everything after frame index 35: the prompt must not change.
    sc.ego.xyz[36:] += 100.0
    sc.actors.xyz[:, 36:] -= 50.0
    sc.actors.present[:, 36:] = False
    for paths in sc.camera_paths.values():
        paths[36:] = [p.with_name("future.jpg") for p in paths[36:]]
    after = build_messages(window_input(history_of(sc, 35), cfg), LabellerConfig().prompt_params())
    assert before == after
    with pytest.raises(ValueError, match="future image"):
        wi = window_input(history_of(sc, 35), cfg)
        dataclasses.replace(wi, images=(CameraImage(0.5, "Camera_Front", "x.jpg"),))
    with pytest.raises(TypeError, match="WindowInput only"):
        build_messages(sc, {})  # a Scenario (with its future) is refused


def test_prompt_content_images_and_radius():
    sc = _scene(80)
    wi = window_input(history_of(sc, 35), WindowConfig())
    assert isinstance(wi, WindowInput)
    assert [(i.time_offset_s, i.camera) for i in wi.images[:3]] == [
        (-1.5, "Camera_FrontLeft"), (-1.5, "Camera_Front"), (-1.5, "Camera_FrontRight")]
    assert len(wi.images) == 12 and wi.images[-1].path.endswith("_036.jpg")
    assert [a.actor_id for a in wi.actors] == [11, 12]  # 13 is 80 m away
    np.testing.assert_allclose(wi.ego_xy[-1], [0, 0]) and np.testing.assert_allclose(wi.ego_xy[0], [-12.0, 0.0])
    msgs = build_messages(wi, LabellerConfig().prompt_params())
    user = msgs[1]["content"]
    assert user[0]["type"] == "text" and "[-12.00, 0.00]" in user[0]["text"]
    assert [c["type"] for c in user[1:13]] == ["image"] * 12 and user[-1]["type"] == "text"


def test_target_schema_variants_and_following_scene():
    sc = _scene(80)
    target, labels = label_window(sc, 35, labeller_config("cv_ttc"))
    CCoTTarget.model_validate(target)
    # The leader 30 m ahead at the same speed: TTC infinite, Safe; the nearest is the side car.
    assert target["risk_estimation"] == {"level": "Safe", "min_ttc_s": None}
    assert labels["critical_object"]["reason"] == "nearest"
    assert target["critical_objects"][0]["id"] == 12 and target["critical_objects"][0]["position"] == "front"
    # The default labeller: without a finite TTC the leader in the ego's own lane is critical, not
    # the nearer car in the next lane (3.5 m to the side, outside the 2 m corridor).
    rollout_target, rollout_labels = label_window(sc, 35, LabellerConfig())
    assert rollout_labels["critical_object"] == {"id": 11, "reason": "corridor_ahead"}
    assert rollout_target["critical_objects"][0]["behavior"] == "going straight"
    assert target["scene_description"] == {"weather": "clear", "time_of_day": "noon", "road_layout": "four-way junction"}
    record = {"messages": build_messages(window_input(history_of(sc, 35), WindowConfig()),
                                         labels["prompt_params"], "full", target),
              "target": target, "labels": labels}
    assert set(target_for_variant(target, "wo_cot")) == {"action_planning"}
    assert "counterfactual_reasoning" not in target_for_variant(target, "wo_cf")
    assert "meta_action" not in target_for_variant(target, "wo_meta")["action_planning"]
    for variant in ("full", "wo_cot", "wo_cf", "wo_meta"):
        msgs = messages_for_variant(record, variant)
        assert msgs[-1]["content"][0]["text"] == target_to_json(target_for_variant(target, variant), variant)
        assert len(messages_for_variant(record, variant, with_answer=False)) == 2
    assert record["messages"] == messages_for_variant(record, "full")


def test_pre_impact_frames_are_unsafe_with_the_partner_as_critical_object():
    sc = _scene(60, accident=True)
    target, labels = label_window(sc, 34, LabellerConfig())
    assert labels["pre_impact"] and target["risk_estimation"]["level"] == "Unsafe"
    assert labels["critical_object"] == {"id": 11, "reason": "pre_impact_partner"}


@pytest.mark.parametrize("xy,name", [((10, 0), "front"), ((10, 10), "front-left"), ((0, 5), "left"), ((-5, 5), "back-left"),
                                     ((-5, 0), "back"), ((-5, -5), "back-right"), ((0, -5), "right"), ((5, -5), "front-right")])
def test_relative_position_sectors(xy, name):
    assert relative_position(np.array(xy, float)) == name
