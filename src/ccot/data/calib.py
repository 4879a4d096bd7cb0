"""Calibration pickles, read with a restricted unpickler (they are untrusted input), and written
the way the real files are.

Reading: only the globals that a pickled ``dict`` of numpy arrays needs are admitted, for numpy
1.x and 2.x and pickle protocols 2 to 5; anything else (a class, a function, ``os.system``...) is
refused with an error naming the file. After loading, the object is checked to hold only dicts,
lists, numbers and non-object numpy arrays.

Writing (:func:`dumps_calibration`): protocol 2 with numpy 1.x module paths
(``numpy.core.multiarray._reconstruct``), byte for byte what numpy 1.x writes, so that every
numpy (1.x, which the maintainers' converter needs, and 2.x) loads the files.
"""

from __future__ import annotations

import io
import pickle
import pickletools
from pathlib import Path
from typing import Any

import numpy as np

from ccot.data.errors import DataError

_ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("_codecs", "encode"),  # how Python 3 writes bytes under protocol 2
    }
)
CAMERA_KEYS_PREFIX = ("lidar_to_Camera_", "intrinsic_Camera_")
CALIB_PICKLE_PROTOCOL = 2  # the real files' protocol (mmcv's pickle handler writes protocol 2)
_NUMPY2_CORE, _NUMPY1_CORE = "numpy._core", "numpy.core"  # numpy 2 renamed the module numpy 1 pickles name


def dumps_calibration(calib: dict) -> bytes:
    """Pickle a calibration dict as numpy 1.x writes it: protocol 2, ``numpy.core.*`` globals.

    numpy 2 pickles name ``numpy._core.multiarray._reconstruct``, which no numpy before 1.26 can
    import; numpy 2 still reads the 1.x name. The pickle is written by the standard pickler and
    only the module of each ``GLOBAL`` opcode is rewritten (protocol 2 has no frames, and memo
    indices do not depend on byte offsets, so nothing else moves).
    """
    blob = pickle.dumps(calib, protocol=CALIB_PICKLE_PROTOCOL)
    out = bytearray()
    last = 0
    for op, arg, pos in pickletools.genops(blob):
        if op.name == "GLOBAL" and arg.startswith(_NUMPY2_CORE + "."):
            module, name = arg.split(" ", 1)
            out += blob[last:pos]
            out += b"c" + (_NUMPY1_CORE + module[len(_NUMPY2_CORE):]).encode() + b"\n" + name.encode() + b"\n"
            last = pos + 1 + len(module) + 1 + len(name) + 1
    out += blob[last:]
    return bytes(out)


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"refused global {module}.{name}")
        return super().find_class(module, name)


def _check_plain(obj: Any, where: str) -> None:
    if isinstance(obj, dict):
        for key, value in obj.items():
            if not isinstance(key, str):
                raise TypeError(f"{where}: dict key {key!r} is not a string")
            _check_plain(value, f"{where}[{key!r}]")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            _check_plain(value, f"{where}[{i}]")
    elif isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"{where}: numpy array of object dtype")
    elif not isinstance(obj, (bool, int, float, np.number, np.bool_)):
        raise TypeError(f"{where}: {type(obj).__name__} is not a dict, list, number or numpy array")


def load_pickle_restricted(path: Path) -> Any:
    """Load ``path`` admitting only dicts, lists, numbers and numpy arrays.

    Raises:
        DataError: the file is missing, is not a pickle, asks for another global, or holds
            something other than plain data.
    """
    path = Path(path)
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        raise DataError(path, "calibration pickle missing (expected a pickled dict of numpy arrays)") from None
    try:
        obj = _RestrictedUnpickler(io.BytesIO(blob)).load()
    except pickle.UnpicklingError as err:
        raise DataError(path, f"unsafe or corrupt calibration pickle: {err}; expected a dict of numpy arrays") from None
    except Exception as err:  # truncated or non-pickle bytes raise many types
        raise DataError(path, f"unreadable calibration pickle ({type(err).__name__}: {err})") from None
    try:
        _check_plain(obj, "pickle")
    except TypeError as err:
        raise DataError(path, f"calibration pickle holds non-plain data: {err}") from None
    return obj


def load_calibration(path: Path, cameras: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """One frame's calibration dict, with the shapes checked.

    Args:
        path: ``calib/<scenario>/<scenario>_NNN.pkl``.
        cameras: camera names whose ``lidar_to_<cam>`` (4x4) and ``intrinsic_<cam>`` (3x3) are required.

    Returns:
        dict of float64 arrays: ``ego_to_world``, ``lidar_to_ego`` and the camera matrices present.
    """
    obj = load_pickle_restricted(path)
    if not isinstance(obj, dict):
        raise DataError(path, f"calibration pickle holds a {type(obj).__name__}; expected a dict")
    required = {"ego_to_world": (4, 4), "lidar_to_ego": (4, 4)}
    for cam in cameras:
        required[f"lidar_to_{cam}"] = (4, 4)
        required[f"intrinsic_{cam}"] = (3, 3)
    out: dict[str, np.ndarray] = {}
    for key, value in obj.items():
        if key in required or key.startswith(CAMERA_KEYS_PREFIX):
            out[key] = np.asarray(value, dtype=np.float64)
    for key, shape in required.items():
        if key not in out:
            raise DataError(path, f"calibration key {key!r} missing (keys present: {sorted(obj)})")
        if out[key].shape != shape:
            raise DataError(path, f"calibration {key!r} has shape {out[key].shape}; expected {shape}")
        if not np.all(np.isfinite(out[key])):
            raise DataError(path, f"calibration {key!r} holds NaN or inf")
    return out
