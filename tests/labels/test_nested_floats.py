"""``nested_floats``: the struct fast path gives numpy's values, and numpy's errors where it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from ccot.labels.rollout import nested_floats

GOOD = [
    ([[0.1, -2.5, 3.0]] * 4, (4, 3)),  # floats as they are
    ([[1, 2, 3], [True, False, 0.5]], (2, 3)),  # ints and bools as numpy converts them
    ([[[1.5, None]], [[float("nan"), 2.0]]], (2, 1, 2)),  # null -> NaN (numpy's nested conversion)
    ([], (0, 30, 3)),  # no actors
]


@pytest.mark.parametrize(("values", "shape"), GOOD)
def test_values_equal_numpy(values, shape):
    got = nested_floats(values, shape)
    want = np.array(values, dtype=np.float64).reshape(shape)
    assert got.dtype == np.float64 and got.shape == shape and got.flags.writeable
    assert got.tobytes() == want.tobytes()  # bit for bit, NaN included


@pytest.mark.parametrize(("values", "shape", "message"), [
    ([[1.0, 2.0]] * 6, (6, 3), "cannot reshape array of size 12 into shape (6,3)"),  # too few numbers
    ([[1.0, 2.0, 3.0]] * 7, (6, 3), "cannot reshape array of size 21 into shape (6,3)"),  # too many: never cut short
    ("x", (6, 3), "could not convert string to float: 'x'"),  # a string where a list belongs
])
def test_refused_input_raises_numpys_error(values, shape, message):
    with pytest.raises(ValueError) as err:
        nested_floats(values, shape)
    assert str(err.value) == message
