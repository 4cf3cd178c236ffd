"""The recording's shared helpers (refgov.recording.style): nice ticks are round numbers
inside the range."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from refgov.recording.style import nice_ticks


@given(lo=st.floats(-10.0, 10.0), span=st.floats(1e-3, 20.0), most=st.integers(3, 8))
@settings(max_examples=200)
def test_nice_ticks_are_round_and_inside(lo, span, most):
    hi = lo + span
    ticks = nice_ticks(lo, hi, most)
    assert 1 <= ticks.size <= most
    assert np.all(ticks >= lo - 1e-9 * span) and np.all(ticks <= hi + 1e-9 * span)
    if ticks.size > 1:
        step = ticks[1] - ticks[0]
        mantissa = step / 10.0 ** np.floor(np.log10(step))
        assert min(abs(mantissa - m) for m in (1.0, 2.0, 2.5, 5.0, 10.0)) < 1e-6
        np.testing.assert_allclose(np.diff(ticks), step, rtol=1e-9)
