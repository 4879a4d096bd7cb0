"""The files follow DeepAccident's on-disk format (docs: /work/shared/reference/deepaccident-format.md)."""

from __future__ import annotations

import pickle
import pickletools
import re

import numpy as np
import pytest
from PIL import Image

from ccot.data.types import AGENTS, CAMERAS, CLASSES, STATIC_ID_MIN
from ccot.sim.rig import Rig

NAME_RE = re.compile(r"^Town\d\d_type\d{3}_subtype\d{4}_scenario\d{5}$")
TYPE_RE = re.compile(r"^type1_subtype[12]_(accident|normal)$")
PRESET_RE = re.compile(r"^(Clear|Cloudy|Wet|WetCloudy|SoftRain|MidRain|HardRain)(Noon|Sunset|Night)$")
FLOAT_RE = re.compile(r"^-?\d+\.\d+(e-?\d+)?$")


def test_layout_and_counts(sim_root):
    root, scenarios = sim_root
    assert len(scenarios) == 5
    assert [s.is_accident for s in scenarios] == [True, False, True, False, True]
    for s in scenarios:
        assert NAME_RE.match(s.name) and TYPE_RE.match(s.scenario_type)
        assert s.type_dir == root / s.scenario_type
    # twins share a name and everything but the collision
    a, n = scenarios[0], scenarios[1]
    assert a.name == n.name and a.scenario_type.replace("accident", "normal") == n.scenario_type
    assert {d.name for d in root.iterdir()} >= {"train.txt", "val.txt", "test.txt"}


def test_meta_files(sim_root):
    root, scenarios = sim_root
    for s in scenarios:
        raw = (s.type_dir / "meta" / f"{s.name}.txt").read_bytes()
        assert b"\r" not in raw and raw.endswith(b"\n")
        lines = raw.decode().split("\n")[:-1]
        assert len(lines) == 7
        assert not lines[0].startswith(" ") and all(line.startswith(" ") and not line.startswith("  ") for line in lines[1:])
        head = lines[0].split(" ")
        assert len(head) == 9 and PRESET_RE.match(head[0])
        assert int(head[8]) == len(s.frames) + 10
        ids = s.meta.agent_ids
        assert lines[2] == f" agents id: {ids['ego']} {ids['ego_behind']} {ids['other']} {ids['other_behind']}"
        assert lines[3] in (" road_type: four-way junction", " road_type: three-way junction")
        assert re.match(r"^ another_vehicle_spawn_side: (left|right|opposite)$", lines[4])
        assert re.match(r"^ ego_vehicle_direction: (straight|left|right)$", lines[5])
        assert re.match(r"^ other_vehicle_direction: (straight|left|right)$", lines[6])
        if s.is_accident:
            assert head[1] == str(ids["ego"]) and head[3] == str(ids["other"])
            assert head[2] in CLASSES and head[4] in CLASSES
            assert float(head[5]) > 0 and head[6] == "same" and head[7] in ("front", "front_side", "rear_side")
            assert lines[1] == " colliding agents: ego other"
        else:
            assert head[1:8] == ["-1"] * 7 and lines[1] == " colliding agents: none none"


def test_twins_share_preset_ids_and_spawns(sim_root):
    _, scenarios = sim_root
    a, n = scenarios[0], scenarios[1]
    assert a.meta.carla_preset == n.meta.carla_preset and a.meta.agent_ids == n.meta.agent_ids
    assert (a.meta.road_type, a.meta.spawn_side, a.meta.ego_direction, a.meta.other_direction) == (
        n.meta.road_type, n.meta.spawn_side, n.meta.ego_direction, n.meta.other_direction)
    assert np.array_equal(a.world.ids, n.world.ids)
    np.testing.assert_allclose(a.world.xyz[:, 0], n.world.xyz[:, 0])  # same spawns at frame 1


def test_frame_files_contiguous(sim_root):
    _, scenarios = sim_root
    for s in scenarios:
        T = len(s.frames)
        assert list(s.frames) == list(range(1, T + 1))
        assert sorted(p.name for p in s.type_dir.iterdir()) == sorted([*AGENTS, "meta"])
        for agent in AGENTS:
            for sub, ext in [("label", "txt"), ("calib", "pkl")] + [(c, "jpg") for c in CAMERAS]:
                folder = s.type_dir / agent / sub / s.name
                names = sorted(p.name for p in folder.iterdir())
                assert names == [f"{s.name}_{f:03d}.{ext}" for f in range(1, T + 1)], (agent, sub)


def test_label_rows(sim_root):
    _, scenarios = sim_root
    for s in scenarios:
        for agent, view in s.agents.items():
            folder = s.type_dir / agent / "label" / s.name
            for f in (1, len(s.frames) // 2, len(s.frames)):
                raw = (folder / f"{s.name}_{f:03d}.txt").read_bytes()
                assert b"\r" not in raw and raw.endswith(b"\n") and not raw.endswith(b"\n\n")
                lines = raw.decode().split("\n")[:-1]
                head = lines[0].split(" ")
                assert len(head) == 2 and all(FLOAT_RE.match(t) for t in head)
                rows = [line.split(" ") for line in lines[1:]]
                assert all(line == line.strip() and "  " not in line for line in lines)
                assert all(len(r) == 13 for r in rows)
                if agent == "infrastructure":  # a fixed rig: no self row, no velocity of its own
                    assert head == ["0.0", "0.0"] and all(r[10] != "-100" for r in rows)
                    assert rows, "the junction rig sees the pair"
                else:
                    assert rows[0][10] == "-100" and rows[0][0] == view.ego.category
                    assert [r[1:3] for r in rows[:1]] == [["0.0", "0.0"]]
                    assert float(rows[0][3]) == -view.ego.lidar_height + view.ego.size[2] / 2
                    assert rows[0][8:10] == head  # self row velocity = header velocity
                    assert sum(r[10] == "-100" for r in rows) == 1
                for r in rows:
                    assert r[0] in CLASSES and r[12] in ("True", "False")
                    assert all(FLOAT_RE.match(t) for t in r[1:10]), r
                    assert re.fullmatch(r"-?\d+", r[10]) and re.fullmatch(r"\d+", r[11])
                    assert -np.pi <= float(r[7]) <= np.pi
                    if int(r[10]) >= STATIC_ID_MIN:
                        assert r[8:10] == ["0.0", "0.0"]
                ids = [int(r[10]) for r in rows[1:]]
                assert len(set(ids)) == len(ids) and all(i >= 1000 for i in ids)


def test_calibration_pickles(sim_root):
    _, scenarios = sim_root
    s = scenarios[0]
    blob = (s.type_dir / "ego_vehicle" / "calib" / s.name / f"{s.name}_001.pkl").read_bytes()
    # Protocol 2 and numpy 1.x module paths, as the real files: every numpy (1.x and 2.x) loads them.
    assert blob[:2] == b"\x80\x02"
    assert {a for op, a, _ in pickletools.genops(blob) if "GLOBAL" in op.name} == {
        "numpy.core.multiarray _reconstruct", "numpy ndarray", "numpy dtype", "_codecs encode"}
    calib = pickle.loads(blob)
    assert type(calib) is dict
    expected = {"ego_to_world", "lidar_to_ego"} | {f"lidar_to_{c}" for c in CAMERAS} | {f"intrinsic_{c}" for c in CAMERAS}
    assert set(calib) == expected
    for key, value in calib.items():
        assert type(value) is np.ndarray and value.dtype == np.float64
        assert value.shape == ((3, 3) if key.startswith("intrinsic") else (4, 4))
    W, H = 64, 36
    for cam in CAMERAS:
        K = calib[f"intrinsic_{cam}"]
        f = K[0, 1]
        hfov = 110.0 if cam == "Camera_Back" else 70.0
        np.testing.assert_allclose(f, (W / 2) / np.tan(np.radians(hfov / 2)))
        np.testing.assert_allclose(K, [[W / 2, f, 0], [H / 2, 0, -f], [1, 0, 0]])
    np.testing.assert_allclose(calib["lidar_to_ego"][:3, :3], np.eye(3))
    assert 1.9 < calib["lidar_to_ego"][2, 3] < 2.5
    front = calib["lidar_to_Camera_Front"]
    np.testing.assert_allclose(front[:3, :3], np.eye(3), atol=1e-12)  # a pure translation
    e2w = calib["ego_to_world"]
    assert e2w[2, 3] == 0.0 and np.allclose(e2w[3], [0, 0, 0, 1])
    np.testing.assert_allclose(e2w[:3, :3] @ e2w[:3, :3].T, np.eye(3), atol=1e-12)


def test_infrastructure_rig_calibration(sim_root):
    _, scenarios = sim_root
    for s in scenarios[:2]:
        folder = s.type_dir / "infrastructure" / "calib" / s.name
        calibs = [pickle.loads(p.read_bytes()) for p in sorted(folder.iterdir())]
        assert len(calibs) == len(s.frames)
        for calib in calibs:
            np.testing.assert_array_equal(calib["lidar_to_ego"], np.eye(4))  # the pose lives in ego_to_world
            np.testing.assert_array_equal(calib["ego_to_world"], calibs[0]["ego_to_world"])  # fixed
            assert set(calib) == {"ego_to_world", "lidar_to_ego"} | {f"{k}_{c}" for k in ("lidar_to", "intrinsic")
                                                                       for c in CAMERAS}
        e2w = calibs[0]["ego_to_world"]
        assert e2w[2, 3] == 3.6  # the sensor height
        # At a corner of the junction, facing its centre (the pair meets near the centre).
        view = s.agents["infrastructure"]
        np.testing.assert_allclose(view.ego.xyz[:, :2], [[e2w[0, 3], -e2w[1, 3]]] * len(s.frames))
        assert view.ego.actor_id is None and not view.ego.size.any() and not view.ego.speed.any()


@pytest.mark.parametrize("width, height", [(1600, 900), (320, 180), (64, 36)])
def test_intrinsics_are_the_real_ones_scaled_exactly(width, height):
    # 1600x900: the real values (f = 1142.518 at 70 deg, 560.2 for the 110 deg Back camera, principal
    # point (800, 450)), which the maintainers' camera loader assumes; smaller sizes scale them exactly.
    real, rig = Rig(1600, 900, 1.94), Rig(width, height, 1.94)
    scale = width / 1600
    assert height / 900 == scale
    for cam in CAMERAS:
        K = rig.intrinsic[cam]
        np.testing.assert_allclose(K[:2], real.intrinsic[cam][:2] * scale, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(K[2], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(real.intrinsic["Camera_Front"][:2, :2], [[800.0, 1142.518], [450.0, 0.0]], atol=1e-3)
    np.testing.assert_allclose(real.intrinsic["Camera_Back"][0, 1], 560.17, atol=0.01)


def test_camera_yaws(sim_root):
    _, scenarios = sim_root
    s = scenarios[0]
    calib = pickle.loads((s.type_dir / "ego_vehicle" / "calib" / s.name / f"{s.name}_001.pkl").read_bytes())
    expected = {"Camera_Front": 0, "Camera_FrontLeft": -55, "Camera_FrontRight": 55, "Camera_Back": 180,
                "Camera_BackLeft": -110, "Camera_BackRight": 110}
    for cam, deg in expected.items():
        cam_to_lidar = np.linalg.inv(calib[f"lidar_to_{cam}"])
        yaw = np.degrees(np.arctan2(cam_to_lidar[1, 0], cam_to_lidar[0, 0]))
        assert abs((yaw - deg + 180) % 360 - 180) < 1e-9, cam


def test_images(sim_root):
    _, scenarios = sim_root
    s = scenarios[0]
    for agent in ("other_vehicle", "infrastructure"):
        for cam in CAMERAS:
            with Image.open(s.type_dir / agent / cam / s.name / f"{s.name}_001.jpg") as im:
                assert im.format == "JPEG" and im.mode == "RGB" and im.size == (64, 36)


def test_split_files(sim_root):
    root, scenarios = sim_root
    seen = {}
    for split in ("train", "val", "test"):
        raw = (root / f"{split}.txt").read_text()
        lines = raw.splitlines()
        assert lines, f"{split}.txt is empty"
        for line in lines:
            stype, name = line.split(" ")
            assert TYPE_RE.match(stype) and NAME_RE.match(name)
            seen[(stype, name)] = split
    assert set(seen) == {(s.scenario_type, s.name) for s in scenarios}
    for s in scenarios:
        assert seen[(s.scenario_type, s.name)] == s.split
    by_name = {}
    for (_, name), split in seen.items():
        by_name.setdefault(name, set()).add(split)
    assert all(len(v) == 1 for v in by_name.values())  # twins in one split
