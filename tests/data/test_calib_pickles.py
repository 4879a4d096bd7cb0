"""Calibration pickles: written as numpy 1.x writes them, read back in both numpy 1.x and 2.x forms."""

from __future__ import annotations

import pickle
import pickletools

import numpy as np
import pytest

from ccot.data.calib import dumps_calibration, load_calibration, load_pickle_restricted
from tests.data.fixtures.calib_numpy1 import CALIB, FIXTURE


def _globals(blob: bytes) -> set[str]:
    return {arg for op, arg, _ in pickletools.genops(blob) if op.name in ("GLOBAL", "STACK_GLOBAL")}


def test_written_bytes_are_what_numpy_1_writes():
    # The fixture was written by numpy 1.23.5 (tests/data/fixtures/calib_numpy1.py says how).
    assert dumps_calibration(CALIB) == FIXTURE.read_bytes()


def test_written_pickle_is_protocol_2_with_numpy_1_module_paths():
    blob = dumps_calibration(CALIB)
    assert blob[:2] == b"\x80\x02"
    assert _globals(blob) == {"numpy.core.multiarray _reconstruct", "numpy ndarray", "numpy dtype", "_codecs encode"}
    # numpy 2 itself would name numpy._core, which numpy < 1.26 cannot import.
    assert "numpy._core.multiarray _reconstruct" in _globals(pickle.dumps(CALIB, protocol=2))


def test_both_numpy_forms_read_back_identically(tmp_path):
    numpy1 = tmp_path / "numpy1.pkl"
    numpy1.write_bytes(FIXTURE.read_bytes())
    plain = pickle.loads(FIXTURE.read_bytes())  # numpy 2 reads the 1.x module path itself
    for protocol in (2, 3, 4, 5):
        numpy2 = tmp_path / f"numpy2_p{protocol}.pkl"
        numpy2.write_bytes(pickle.dumps(CALIB, protocol=protocol))
        a, b = load_pickle_restricted(numpy1), load_pickle_restricted(numpy2)
        assert a.keys() == b.keys() == CALIB.keys()
        for key, value in CALIB.items():
            assert a[key].dtype == b[key].dtype == np.float64
            np.testing.assert_array_equal(a[key], value)
            np.testing.assert_array_equal(b[key], value)
            np.testing.assert_array_equal(plain[key], value)


def test_load_calibration_reads_the_numpy_1_form(tmp_path):
    path = tmp_path / "c.pkl"
    path.write_bytes(dumps_calibration(CALIB))
    out = load_calibration(path, ("Camera_Front",))
    np.testing.assert_array_equal(out["intrinsic_Camera_Front"], CALIB["intrinsic_Camera_Front"])


def test_rewriting_leaves_array_bytes_alone_even_if_they_spell_a_module():
    # Raw array data that happens to contain the text of a numpy 2 GLOBAL must not be touched.
    text = b"cnumpy._core.multiarray\n_reconstruct\n"
    arr = np.frombuffer(text + b"\0" * (-len(text) % 8), dtype=np.uint8).copy()
    back = pickle.loads(dumps_calibration({"a": arr}))
    np.testing.assert_array_equal(back["a"], arr)


@pytest.mark.parametrize("value", [np.float64(2.5), [1, 2.0], {"nested": np.eye(2)}])
def test_other_plain_values_survive(value):
    back = pickle.loads(dumps_calibration({"v": value}))
    assert repr(back["v"]) == repr(value)
