"""Check that DeepAccident's own converter, under a numpy 1.x, reads a fresh ccot simulate root.

Issue 9's done-when figure: the maintainers' converter logic (``tests/data/maintainers_converter.py``,
written from the behaviour of their ``tools/data_converter/carla_converter.py``) runs under a real
numpy 1.x interpreter, with ``np.float`` and no shim, on a fresh 1600x900 root with all five agents,
and agrees with ccot's loader on every box. Not part of the test suite (it needs a second
interpreter and renders full-size images); the suite runs the same client under the current numpy.

    python3 -m venv /tmp/np1 && /tmp/np1/bin/pip install numpy==1.23.5
    .venv/bin/python scripts/check_maintainers_converter.py --numpy1-python /tmp/np1/bin/python
    .venv/bin/python scripts/check_maintainers_converter.py --numpy1-python /tmp/np1/bin/python \\
        --scenarios 6 --seed 3 --width 320 --height 180      # other seeds / the small size

Steps: (1) ``ccot simulate`` (this interpreter) writes the root; (2) the numpy-1.x interpreter runs
the client in train/val mode and in test mode and writes its infos as JSON; (3) every box of those
infos is compared with ccot's loader (positions, yaws, sizes, stored and recomputed velocities, ego
poses); (4) what their camera loader assumes is checked: JPEGs of 1600x900 with the principal point
at (800, 450) and f = 1142.518 px for the 70 deg cameras. Prints the figures; exit 1 on any mismatch.
"""

from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the client lives in tests/data/ (shared with the test suite)

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402
from tests.data.maintainers_converter import CAMERA_TYPES, compare_with_loader  # noqa: E402

from ccot.config import compose  # noqa: E402
from ccot.data.calib import dumps_calibration  # noqa: E402
from ccot.sim.cli import run as simulate  # noqa: E402

CLIENT = REPO / "tests" / "data" / "maintainers_converter.py"
REAL_SIZE = (1600, 900)
REAL_FOCAL_70DEG_PX = 1142.518


def run_client(python: str, root: Path, out: Path, test: bool) -> dict:
    cmd = [python, "-W", "ignore::DeprecationWarning", str(CLIENT), str(root), str(out)] + (["--test"] if test else [])
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=str(root))  # not the repo: no ccot on sys.path
    if done.returncode != 0:
        raise SystemExit(f"the converter client failed under {python}:\n{done.stdout}\n{done.stderr}")
    print("  " + done.stdout.strip())
    return json.loads(out.read_text())


def pickle_forms_under_numpy1(python: str, tmp: Path) -> str:
    """Which calibration pickle forms the numpy-1.x interpreter can load: numpy 2's own, and ccot's."""
    calib = {"ego_to_world": np.eye(4), "intrinsic_Camera_Front": np.eye(3)}
    (tmp / "numpy2.pkl").write_bytes(pickle.dumps(calib, protocol=2))
    (tmp / "ccot.pkl").write_bytes(dumps_calibration(calib))
    code = ("import pickle, sys\nfor p in sys.argv[1:]:\n    try:\n        pickle.load(open(p, 'rb')); print(p, 'loads')\n"
            "    except Exception as e:\n        print(p, type(e).__name__, e)")
    out = subprocess.run([python, "-c", code, str(tmp / "numpy2.pkl"), str(tmp / "ccot.pkl")], capture_output=True,
                         text=True, check=True).stdout
    return out.replace(str(tmp) + "/", "").strip()


def check_images(infos: dict, width: int, height: int) -> tuple[int, list[str]]:
    """What LoadMultiViewImageFromFiles_DeepAccident assumes of every camera of every info."""
    problems, opened = [], 0
    for split_infos in infos.values():
        for info in split_infos:
            for cam in CAMERA_TYPES:
                c = info["cams"][cam]
                with Image.open(c["image_path"]) as im:
                    opened += 1
                    if im.format != "JPEG" or im.size != (width, height):
                        problems.append(f"{c['image_path']}: {im.format} {im.size}, expected JPEG {(width, height)}")
                K = c["camera_intrinsic_matrix"]
                if (K[0][0], K[1][0]) != (width / 2, height / 2):
                    problems.append(f"{c['image_path']}: principal point {(K[0][0], K[1][0])}")
                if (width, height) == REAL_SIZE and cam != "Camera_Back" and abs(K[0][1] - REAL_FOCAL_70DEG_PX) > 1e-3:
                    problems.append(f"{c['image_path']}: f = {K[0][1]} px, expected {REAL_FOCAL_70DEG_PX}")
    return opened, problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--numpy1-python", required=True, help="an interpreter with numpy 1.x (and nothing else needed)")
    ap.add_argument("--scenarios", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=REAL_SIZE[0])
    ap.add_argument("--height", type=int, default=REAL_SIZE[1])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="simulate here and keep the root (default: a temp dir)")
    args = ap.parse_args()
    version = subprocess.run([args.numpy1_python, "-c", "import numpy; print(numpy.__version__)"],
                             capture_output=True, text=True, check=True).stdout.strip()
    if not version.startswith("1."):
        raise SystemExit(f"{args.numpy1_python} has numpy {version}; expected a numpy 1.x")
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp) / "sim"
        t0 = time.perf_counter()
        simulate(compose("simulate", [f"out_dir={root}", f"num_scenarios={args.scenarios}", f"seed={args.seed}",
                                      f"image.width={args.width}", f"image.height={args.height}", "progress=false",
                                      f"num_workers={args.workers}", "overwrite=true"]))
        print(f"simulated in {time.perf_counter() - t0:.0f} s: {root}")
        trainval = run_client(args.numpy1_python, root, Path(tmp) / "trainval.json", test=False)
        test = run_client(args.numpy1_python, root, Path(tmp) / "test.json", test=True)
        stats = compare_with_loader(str(root), trainval["infos"])
        opened, problems = check_images({**trainval["infos"], **test["infos"]}, args.width, args.height)
        forms = pickle_forms_under_numpy1(args.numpy1_python, Path(tmp))
    print(f"calibration pickles under numpy {version}: " + "; ".join(forms.splitlines()))
    print(f"converter client: numpy {trainval['numpy']} (Python {trainval['python']}), calib via {trainval['load']}")
    print(f"  infos: {', '.join(f'{k} {len(v)}' for k, v in {**trainval['infos'], **test['infos']}.items())}; "
          f"per agent {stats['agents']}")
    print(f"  boxes compared with ccot's loader: {stats['boxes']} object boxes + {stats['self_boxes']} self boxes; "
          f"fewest boxes in one info {stats['min_boxes_per_info']}")
    print(f"  max difference: position {stats['max_pos_m']:.2e} m, yaw {stats['max_yaw_rad']:.2e} rad, size "
          f"{stats['max_size_m']:.2e} m, stored velocity {stats['max_stored_velocity_mps']:.2e} m/s, "
          f"ego pose {stats['max_ego_pose_m']:.2e} m, ego header velocity {stats['max_ego_speed_header_mps']:.2e} m/s")
    print(f"  ccot's default (recomputed) velocity vs the converter's: max {stats['max_recomputed_velocity_mps']:.3f} m/s "
          "per component")
    print(f"  camera images opened {opened}: {len(problems)} problems against the camera loader's assumptions")
    for line in (stats["mismatches"] + problems)[:20]:
        print("  MISMATCH " + line)
    ok = not stats["mismatches"] and not problems
    print("AGREE on every box" if ok else "DISAGREE")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
