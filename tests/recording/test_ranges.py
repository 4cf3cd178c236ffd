"""Where the recording's time plots open (refgov.recording.ranges): the transient window
ends after every series has settled, a value range holds the data and only the limits
near it, and a legend covers no data point. Properties over random step responses."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from refgov.recording.ranges import (
    CORNERS,
    LEGEND_PAD_PX,
    LEGEND_ROW_PX,
    LEGEND_WIDTH_PX,
    PAD_SHARE,
    SETTLE_FRACTION,
    WINDOW_FACTOR,
    legend_place,
    round_up,
    transient_window_s,
    value_range,
)

SETTINGS = settings(max_examples=120)


@st.composite
def responses(draw):
    """(t, q): a few damped step responses (or a joint at rest) on a run of 1-6 s."""
    steps = draw(st.integers(200, 3000))
    t = np.linspace(0.0, draw(st.floats(1.0, 6.0)), steps)
    columns = []
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.booleans()):
            columns.append(np.full(steps, draw(st.floats(-2.0, 2.0))))
            continue
        tau = draw(st.floats(0.01, 1.5))
        omega = draw(st.floats(0.0, 40.0))
        start, goal = draw(st.floats(-2.0, 2.0)), draw(st.floats(-2.0, 2.0))
        columns.append(goal + (start - goal) * np.exp(-t / tau) * np.cos(omega * t))
    return t, np.stack(columns, axis=1)


@given(responses())
@SETTINGS
def test_the_window_ends_after_every_series_settles(data) -> None:
    t, q = data
    t0, t1 = transient_window_s(t, [q])
    assert t0 == t[0] and t1 <= t[-1]
    span = q.max(axis=0) - q.min(axis=0)
    moving = span > 0
    off = np.abs(q[:, moving] - q[-1, moving]) > SETTLE_FRACTION * span[moving]
    late = np.flatnonzero(off.any(axis=1))
    if t1 < t[-1]:
        # settled before t1 / WINDOW_FACTOR, and the window is not much longer than that
        settle = t[late[-1] + 1] if late.size else t[0]
        assert settle <= (t1 - t0) / WINDOW_FACTOR + t0 + 1e-9
        assert t1 - t0 <= max(2 * WINDOW_FACTOR * (settle - t0), 20 * (t[1] - t[0])) + 1e-9
    if not moving.any():
        assert (t0, t1) == (t[0], t[-1])


@given(st.floats(1e-4, 1e4))
@settings(max_examples=200)
def test_round_up_is_a_round_number_not_below(x) -> None:
    up = round_up(x)
    step = 10.0 ** np.floor(np.log10(x))
    assert x <= up * (1 + 1e-9) and up < 2 * x + 1e-9 * step
    assert abs(up / step - round(up / step)) < 1e-6


@given(responses(), st.floats(-3.0, 3.0), st.floats(0.1, 3.0))
@SETTINGS
def test_a_range_holds_the_data_and_only_the_limits_near_it(data, lo_off, width) -> None:
    """The range holds the data and every limit within half the data's span of it, and
    is at most twice as wide as those (padded): a far limit does not squash the curves;
    it holds two labelled ticks."""
    _, q = data
    limits = (q.min() - lo_off, q.min() - lo_off + width)
    lo, hi = value_range([q], near=limits, min_span=0.05)
    assert lo <= q.min() and q.max() <= hi and hi - lo >= 0.05
    reach = 0.5 * max(np.ptp(q), 0.05)
    near = [x for x in limits if q.min() - reach <= x <= q.max() + reach]
    assert all(lo <= x <= hi for x in near)
    held = max([q.max(), *near]) - min([q.min(), *near])
    padded = max(held, 0.05) * (1 + 2 * PAD_SHARE)
    # widened to labelled ticks only from one tick inside to the two around it: at most 2x
    assert hi - lo <= 2 * padded + 1e-9
    # at least two labelled ticks (multiples of the power of ten below the span) inside
    step = 10.0 ** np.floor(np.log10(hi - lo))
    assert np.floor(hi / step + 1e-9) - np.ceil(lo / step - 1e-9) >= 1


@given(responses(), st.integers(1, 6), st.floats(150.0, 600.0), st.floats(120.0, 400.0))
@SETTINGS
def test_the_legend_covers_no_data(data, entries, width_px, height_px) -> None:
    """In the corner legend_place picks, with the range it returns, the legend's box
    holds no data point (resampled as the plot draws them), whenever the box fits."""
    t, q = data
    series = [(t, q[:, c]) for c in range(q.shape[1])]
    y0 = value_range([q], min_span=0.05)
    corner, (lo, hi) = legend_place(series, [], (t[0], t[-1]), y0, entries, (width_px, height_px))
    assert corner in CORNERS and lo <= y0[0] and y0[1] <= hi
    box_w = LEGEND_WIDTH_PX / width_px
    box_h = (LEGEND_PAD_PX + LEGEND_ROW_PX * entries) / height_px
    if box_w > 0.9 or box_h > 0.8:
        return  # the box is clipped to the plot: no promise
    grid = np.linspace(t[0], t[-1], 400)
    x = (grid - t[0]) / (t[-1] - t[0])
    for _, values in series:
        y = (np.interp(grid, t, values) - lo) / (hi - lo)
        in_x = x <= box_w if corner.startswith("Left") else x >= 1 - box_w
        in_y = y >= 1 - box_h if corner.endswith("Top") else y <= box_h
        assert not np.any(in_x & in_y), corner
