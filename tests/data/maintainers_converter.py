"""A client of DeepAccident's own converter, written from its behaviour, and its comparison with ccot.

The dataset's maintainers turn a DeepAccident root into mmdet3d "infos" with
``tools/data_converter/carla_converter.py`` (``create_carla_infos`` -> ``_fill_trainval_infos``,
repository tianqi-wang1996/DeepAccident, read at commit 728e366). :func:`create_carla_infos`
below reads a root exactly the way that code does (no code is copied; every step is its
behaviour, with the line numbers of that file):

- the scene lists: ``train.txt`` and ``val.txt`` at the root (``test.txt`` in test mode), each
  line ``rstrip()``-ed and ``split(' ')`` into (scenario type, scenario name) (:41-51);
- the frames of a scene: ``glob`` of ``<type>/ego_vehicle/label/<name>/*``, the frame name is
  the file name up to its first dot, the frame number ``int`` of what follows the last ``_``;
  the keyframes are those with ``(last - number) % 5 == 0`` (:139-150);
- every keyframe of each of the five agents, hard-coded as ego_vehicle, other_vehicle,
  ego_vehicle_behind, other_vehicle_behind, infrastructure (:152): its calibration pickle through
  ``mmcv.load`` (a plain ``pickle.load`` for ``.pkl``), a y-reversal matrix built with
  ``.astype(np.float)`` (computed, then unused: the lines applying it are commented out, :170-177),
  ``lidar_to_ego``/``ego_to_world`` and, for six cameras, ``lidar_to_<cam>`` and
  ``intrinsic_<cam>`` taken as stored (:188-218);
- outside test mode the label file (:225-292): lines ``rstrip('\\n')``-ed; line 1 ``split(' ')``
  gives ``vehicle_speed_x``/``_y`` as stored; every later line with more than one ``' '``-token
  is a box: class = token 0, ``x y z l w h yaw`` = floats of tokens 1-7 with the yaw negated and
  y kept (:252-262), velocity = tokens 8-9 with vy negated (:265-268), id / points / visibility
  from the last three tokens (:271-276); arrays ``gt_names``, ``gt_boxes`` (N, 7),
  ``gt_velocity`` (N, 2), ``vehicle_id``, ``num_lidar_pts``, ``camera_visibility``.

The maintainers pin numpy < 1.20; ``np.float`` is gone from numpy 1.24 on. Run this module with
a numpy 1.x interpreter that has nothing else installed (``scripts/check_maintainers_converter.py``
does, and measures the agreement with ccot's loader); the test suite runs the same code under the
current numpy with the one shim numpy 2 requires (``np.float = float``).

Only the standard library and numpy are imported at module level, so that a bare numpy 1.x venv
runs it: ``python tests/data/maintainers_converter.py ROOT OUT.json [--test]``.
"""

from __future__ import annotations

import glob
import json
import math
import os.path as osp
import pickle
import sys
from typing import Any

import numpy as np

VEHICLE_NAMES = ("ego_vehicle", "other_vehicle", "ego_vehicle_behind", "other_vehicle_behind", "infrastructure")
CAMERA_TYPES = ("Camera_FrontLeft", "Camera_Front", "Camera_FrontRight", "Camera_BackLeft", "Camera_Back",
                "Camera_BackRight")
KEYFRAME_STEP = 5  # frames: 2 Hz keyframes anchored at the last frame


def mmcv_load(path: str) -> Any:
    """What ``mmcv.load`` does with a ``.pkl`` path: an unrestricted ``pickle.load`` of the file."""
    with open(path, "rb") as fh:
        return pickle.load(fh)


def read_scene_list(root: str, split: str) -> list[tuple[str, str]]:
    with open(osp.join(root, f"{split}.txt")) as fh:
        return [(line.rstrip().split(" ")[0], line.rstrip().split(" ")[1]) for line in fh]


def _keyframes(root: str, scenario_type: str, prefix: str) -> tuple[list[str], int]:
    files = glob.glob(osp.join(root, scenario_type, "ego_vehicle", "label", prefix) + "/*")
    names = [path.split("/")[-1].split(".")[0] for path in files]
    last = max(int(name.split("_")[-1]) for name in names)
    return [name for name in names if (last - int(name.split("_")[-1])) % KEYFRAME_STEP == 0], last


def _label_fields(label_path: str) -> dict[str, Any]:
    with open(label_path) as fh:
        lines = [line.rstrip("\n") for line in fh]
    fields: dict[str, Any] = {"vehicle_speed_x": float(lines[0].split(" ")[0]),
                              "vehicle_speed_y": float(lines[0].split(" ")[1])}
    boxes = []
    for line in lines[1:]:
        tokens = line.split(" ")
        if len(tokens) <= 1:
            continue
        box = [float(t) for t in tokens[1:8]]
        box[6] = -box[6]  # the yaw is negated, the box y is kept
        velocity = [float(tokens[8]), -float(tokens[9])]  # vy is negated
        boxes.append((tokens[0], box, velocity, int(tokens[-3]), int(tokens[-2]), 1 if tokens[-1] == "True" else 0))
    fields["gt_names"] = np.array([b[0] for b in boxes]).reshape(-1)
    fields["gt_boxes"] = np.array([b[1] for b in boxes]).reshape(-1, 7)
    fields["gt_velocity"] = np.array([b[2] for b in boxes]).reshape(-1, 2)
    fields["vehicle_id"] = np.array([b[3] for b in boxes]).reshape(-1)
    fields["num_lidar_pts"] = np.array([b[4] for b in boxes]).reshape(-1)
    fields["camera_visibility"] = np.array([b[5] for b in boxes]).reshape(-1)
    return fields


def scene_infos(root: str, scenario_type: str, prefix: str, test: bool = False, load=mmcv_load) -> list[dict]:
    """The infos of one scene: every keyframe of every one of the five agents."""
    keyframes, last = _keyframes(root, scenario_type, prefix)
    infos = []
    for vehicle in VEHICLE_NAMES:
        for frame_name in keyframes:
            agent_dir = osp.join(root, scenario_type, vehicle)
            calib = load(osp.join(agent_dir, "calib", prefix, frame_name + ".pkl"))
            # The converter builds a y-reversal matrix here and never applies it; building it is what
            # needs np.float (numpy < 1.24).
            _y_reverse = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                                   [0.0, 0.0, 0.0, 1.0]]).astype(np.float)
            info: dict[str, Any] = {
                "scenario_type": scenario_type,
                "vehicle_name": vehicle,
                "scene_name": scenario_type + "_" + prefix.split("_")[0] + "_" + prefix.split("_")[-1],
                "lidar_prefix": scenario_type + "_" + vehicle + "_" + frame_name,
                "lidar_path": osp.join(agent_dir, "lidar01", prefix, frame_name + ".npz"),
                "bev_path": osp.join(agent_dir, "BEV_instance_camera", prefix, frame_name + ".npz"),
                "timestamp": int(frame_name.split("_")[-1]),
                "scenario_length": last,
                "cams": {},
                "lidar_to_ego_matrix": calib["lidar_to_ego"],
                "ego_to_world_matrix": calib["ego_to_world"],
            }
            for cam in CAMERA_TYPES:
                info["cams"][cam] = {
                    "image_path": osp.join(agent_dir, cam, prefix, frame_name + ".jpg"),
                    "lidar_to_camera_matrix": calib["lidar_to_" + cam],
                    "camera_intrinsic_matrix": calib["intrinsic_" + cam],
                    "timestamp": info["timestamp"],
                }
            if not test:
                info.update(_label_fields(osp.join(agent_dir, "label", prefix, frame_name + ".txt")))
            infos.append(info)
    return infos


def create_carla_infos(root: str, test: bool = False, load=mmcv_load) -> dict[str, list[dict]]:
    """``{"train": infos, "val": infos}`` (or ``{"test": infos}``) as the converter fills them
    (before its shuffle, which only reorders them)."""
    splits = ("test",) if test else ("train", "val")
    return {split: [info for scenario_type, prefix in read_scene_list(root, split)
                    for info in scene_infos(root, scenario_type, prefix, test, load)] for split in splits}


# ----------------------------------------------------------------------------------------------
# Comparison with ccot's loader (imports ccot; not needed to run the client itself)


def to_jsonable(obj: Any) -> Any:
    """Infos as JSON (arrays as nested lists; Python floats keep every bit through ``repr``)."""
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(angle), np.cos(angle))


def compare_with_loader(root: str, infos: dict[str, list[dict]]) -> dict[str, Any]:
    """Every box of every info against ccot's loader of the same root, in ccot's right-handed world.

    A converter box (agent LiDAR frame, yaw negated) goes to the CARLA world with the info's own
    ``ego_to_world @ lidar_to_ego``, then y is negated; its yaw there is ``-(-yaw) + yaw(pose)``
    negated, i.e. ``box_yaw - yaw(pose)``. Object rows are matched to ccot's actor tracks by id at
    the info's frame; the self row (id -100) to ccot's ego box. Velocities: the converter's
    (vx, -vy) against ccot's ``stored_velocity`` (the same reading of the file) and against
    ccot's default, recomputed velocity.

    Returns:
        counts and maximum differences (m, rad, m/s), plus ``mismatches``: one line per box
        that ccot does not have or reads differently (empty when they agree on every box).
    """
    from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario

    refs = {(r.scenario_type, r.name): r for r in discover_scenarios(root)}
    cache: dict[tuple[str, str, str], Any] = {}
    stats = {"infos": 0, "boxes": 0, "self_boxes": 0, "max_pos_m": 0.0, "max_yaw_rad": 0.0, "max_size_m": 0.0,
             "max_stored_velocity_mps": 0.0, "max_recomputed_velocity_mps": 0.0, "max_ego_pose_m": 0.0,
             "max_ego_speed_header_mps": 0.0, "agents": {}, "min_boxes_per_info": math.inf}
    mismatches: list[str] = []
    for split_infos in infos.values():
        for info in split_infos:
            stype, vehicle = info["scenario_type"], info["vehicle_name"]
            name = info["lidar_path"].split("/")[-2]
            key = (stype, name, vehicle)
            if key not in cache:
                cache[key] = load_scenario(refs[(stype, name)], LoaderConfig(agent=vehicle))
            sc = cache[key]
            t = sc.frame_index(int(info["timestamp"]))
            where = f"{stype}/{name} {vehicle} frame {info['timestamp']}"
            stats["infos"] += 1
            stats["agents"][vehicle] = stats["agents"].get(vehicle, 0) + 1
            pose = np.asarray(info["ego_to_world_matrix"]) @ np.asarray(info["lidar_to_ego_matrix"])
            e2w = np.asarray(info["ego_to_world_matrix"])
            ego_rh = e2w[:3, 3] * [1.0, -1.0, 1.0]
            stats["max_ego_pose_m"] = max(stats["max_ego_pose_m"], float(np.abs(ego_rh - sc.ego.xyz[t]).max()))
            header = np.array([info["vehicle_speed_x"], -info["vehicle_speed_y"]])  # stored raw; ccot negates vy
            stats["max_ego_speed_header_mps"] = max(stats["max_ego_speed_header_mps"],
                                                    float(np.abs(header - sc.ego.stored_velocity[t]).max()))
            boxes = np.asarray(info["gt_boxes"], dtype=np.float64).reshape(-1, 7)
            ids = np.asarray(info["vehicle_id"]).reshape(-1)
            vel = np.asarray(info["gt_velocity"], dtype=np.float64).reshape(-1, 2)
            stats["min_boxes_per_info"] = min(stats["min_boxes_per_info"], len(boxes))
            seen = set()
            for box, actor_id, v in zip(boxes, ids.tolist(), vel, strict=True):
                if actor_id == -100:
                    stats["self_boxes"] += 1
                    d = float(np.abs(box[3:6] - sc.ego.size).max())
                    stats["max_size_m"] = max(stats["max_size_m"], d)
                    if d > 1e-9 or sc.is_fixed_rig:
                        mismatches.append(f"{where}: self box {box[3:6].tolist()} vs ccot ego size {sc.ego.size}")
                    continue
                if actor_id == -1:
                    continue  # untracked: ccot drops and counts these rows
                stats["boxes"] += 1
                k = sc.actors.index_of(actor_id)
                if k is None or not sc.actors.present[k, t]:
                    mismatches.append(f"{where}: box of id {actor_id} not in ccot's tracks at this frame")
                    continue
                seen.add(actor_id)
                world_lh = pose @ np.append(box[:3], 1.0)
                pos = float(np.abs(world_lh[:3] * [1.0, -1.0, 1.0] - sc.actors.xyz[k, t]).max())
                yaw = float(abs(_wrap(box[6] - math.atan2(pose[1, 0], pose[0, 0]) - sc.actors.yaw[k, t])))
                size = float(np.abs(box[3:6] - sc.actors.sizes[k]).max())
                stored = float(np.abs(v - sc.actors.stored_velocity[k, t]).max())
                recomputed = float(np.abs(v - sc.actors.velocity[k, t]).max())
                for stat, value in (("max_pos_m", pos), ("max_yaw_rad", yaw), ("max_size_m", size),
                                    ("max_stored_velocity_mps", stored), ("max_recomputed_velocity_mps", recomputed)):
                    stats[stat] = max(stats[stat], value)
                if pos > 1e-6 or yaw > 1e-9 or size > 1e-9 or stored > 1e-9:
                    mismatches.append(f"{where}: id {actor_id} differs (pos {pos:.2e} m, yaw {yaw:.2e} rad, "
                                      f"size {size:.2e} m, stored velocity {stored:.2e} m/s)")
            ccot_ids = set(sc.actors.ids[sc.actors.present[:, t]].tolist())
            if ccot_ids != seen:
                mismatches.append(f"{where}: ccot has ids {sorted(ccot_ids - seen)} the converter has not")
    stats["mismatches"] = mismatches
    return stats


def _calib_loader():
    """The real ``mmcv.load`` where mmcv (1.x) is installed, else what it does for ``.pkl``."""
    try:
        import mmcv  # type: ignore[import-not-found]
    except ImportError:
        return mmcv_load, "pickle.load (what mmcv.load does for .pkl; mmcv is not installed)"
    return mmcv.load, f"mmcv.load (mmcv {mmcv.__version__})"


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3) or (len(argv) == 3 and argv[2] != "--test"):
        print("usage: python tests/data/maintainers_converter.py ROOT OUT.json [--test]", file=sys.stderr)
        return 2
    root, out = argv[0], argv[1]
    load, how = _calib_loader()
    infos = create_carla_infos(root, test=len(argv) == 3, load=load)
    with open(out, "w") as fh:
        json.dump({"numpy": np.__version__, "python": sys.version.split()[0], "load": how,
                   "infos": to_jsonable(infos)}, fh)
    counts = {split: len(v) for split, v in infos.items()}
    print(f"maintainers' converter logic under numpy {np.__version__}: infos {counts} -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
