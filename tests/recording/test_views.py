"""The views' legibility (refgov.recording.views): the limit lines in two colours, the
commanded torque shown over the applied one."""

from __future__ import annotations

from helpers.rrd import first_static


def test_limits_are_two_colours_and_commanded_torque_shows_over_applied(paper_run):
    _, rrd = paper_run
    for base in ("/joints/shoulder", "/torques/shoulder"):
        lo = first_static(rrd, f"{base}/limit_lo", "SeriesLines:colors")
        hi = first_static(rrd, f"{base}/limit_hi", "SeriesLines:colors")
        assert lo != hi
    width = {
        leaf: first_static(rrd, f"/torques/elbow/{leaf}", "SeriesLines:widths")[0]
        for leaf in ("commanded", "applied")
    }
    assert width["applied"] > 2 * width["commanded"]
    applied_rgba = first_static(rrd, "/torques/elbow/applied", "SeriesLines:colors")[0]
    assert applied_rgba & 0xFF < 255  # translucent: the commanded line shows through
