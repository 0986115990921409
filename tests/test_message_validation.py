"""cdpr_common.messages.finite_array: the one validation every received vector goes through."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cdpr_common.messages import InvalidMessage, finite_array


@pytest.mark.parametrize(
    "bad, why",
    [
        ([1.0, float("nan")], "non-finite"),
        ([float("-inf"), 1.0], "non-finite"),
        ([1.0, -2e6], "implausible magnitude 2e+06"),
        ([1.0, 2.0, 3.0], "expected 2"),
    ],
)
def test_rejects_with_the_field_named(bad, why):
    with pytest.raises(InvalidMessage, match="^" + re.escape(f"tension_cmd.tensions: {why}")):
        finite_array(bad, "tension_cmd.tensions", 2, max_abs=1e6)


def test_accepts_values_at_the_limit_and_returns_floats():
    out = finite_array([-1e6, 0, 3], "x", 3, max_abs=1e6)
    assert out.dtype == float and np.array_equal(out, [-1e6, 0.0, 3.0])
    assert finite_array([], "empty").size == 0
