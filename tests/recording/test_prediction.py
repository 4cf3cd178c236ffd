"""The prediction plots (refgov.recording.prediction): round tick labels, the angle labels
left of the axis."""

from __future__ import annotations

from helpers.rrd import first_static


def test_prediction_tick_labels_are_round_and_left_of_the_axis(paper_run):
    result, rrd = paper_run
    for name in result.arm.joint_names:
        base = f"/governor/prediction/frame/{name}"
        axes = first_static(rrd, f"{base}/axes", "LineStrips2D:strips")
        x_axis = axes[0][0][0]  # the left axis (first strip: top-left, bottom-left, right)
        labels = first_static(rrd, f"{base}/ticks", "Points2D:labels")
        points = first_static(rrd, f"{base}/ticks", "Points2D:positions")
        numeric = [(t, p) for t, p in zip(labels, points, strict=True) if t[0] in "-0123456789"]
        values = [float(t) for t, _ in numeric]
        assert all(round(v, 2) == v for v in values), labels
        angle_labels = [p for _, p in numeric if p[0] < x_axis]
        assert len(angle_labels) >= 2, labels  # angle labels sit left of the axis
        width = axes[0][2][0] - x_axis
        assert all(p[0] <= x_axis - 0.1 * width for p in angle_labels)
