"""The shared test helpers of conftest.py hold what they promise."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import TOLERANCES, assert_close


@pytest.mark.parametrize("kind", sorted(TOLERANCES))
def test_assert_close_bites_just_past_its_tolerance(kind):
    rtol, atol = TOLERANCES[kind]
    ref = np.array([1.0, -250.0, 0.0])
    inside = ref + 0.5 * (rtol * np.abs(ref) + atol)
    outside = ref + 2.0 * (rtol * np.abs(ref) + atol)
    assert_close(inside, ref, kind)
    for i in range(ref.size):  # every entry is checked, the zero one against atol alone
        bad = inside.copy()
        bad[i] = outside[i]
        with pytest.raises(AssertionError):
            assert_close(bad, ref, kind)


def test_unknown_tolerance_is_refused():
    with pytest.raises(KeyError):
        assert_close(1.0, 1.0, "loose")
