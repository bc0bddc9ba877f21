"""The comparison rule of the test tree (test/tolerance.py) passes rounding and still fails."""
from __future__ import annotations

import numpy as np
import pytest

from .tolerance import assert_close_on_scale, error_on_scale


def test_an_entry_zero_up_to_rounding_is_judged_on_the_quantitys_scale():
    # the failure of issue 20: 130 kg of soil, the first 46 mg of it off by 9e-17 kg
    desired = np.array([0.0, 4.605887325194128e-05, 65.0, 130.0])
    actual = desired + np.array([0.0, -8.8e-17, 1.4e-14, 0.0])
    with pytest.raises(AssertionError):  # what a relative tolerance does with it
        np.testing.assert_allclose(actual, desired, rtol=1e-12)
    assert_close_on_scale(actual, desired, rel=1e-12)
    assert error_on_scale(actual, desired) == pytest.approx(1.4e-14 / 130.0)


def test_a_real_difference_still_fails_and_names_the_entry():
    desired = np.array([[1.0, -2.0, 3.0], [0.0, 1e-3, 4.0]])
    actual = desired.copy()
    actual[1, 1] += 4e-11  # 1e-11 of the scale (4), beyond 1e-12
    with pytest.raises(AssertionError, match=r'worst\[1, stick\]'):
        assert_close_on_scale(actual, desired, names=('boom', 'stick', 'bucket'))
    assert_close_on_scale(actual, desired, rel=1e-10)


def test_zero_nan_and_floor():
    zero = np.zeros(3)
    assert_close_on_scale(zero, zero)                       # equal on a zero scale
    with pytest.raises(AssertionError):
        assert_close_on_scale(zero + 1e-300, zero)          # a zero scale is exact
    assert_close_on_scale(zero + 1e-13, zero, floor=1.0)    # unless floored
    assert error_on_scale(zero + 1e-300, zero) == float('inf')
    assert_close_on_scale([np.nan, 1.0], [np.nan, 1.0])
    with pytest.raises(AssertionError):
        assert_close_on_scale([np.nan, 1.0], [0.0, 1.0])
    with pytest.raises(AssertionError, match='shapes differ'):
        assert_close_on_scale(np.zeros(3), np.zeros(4))
