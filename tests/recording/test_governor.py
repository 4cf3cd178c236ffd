"""The governor's part of recording.rrd (refgov.recording.governor): with the trace's
``active_rows`` the count of each joint's rows by kind (angle, torque, increment) and
side, beside the total; and the robust estimate in one plot per unit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from helpers.rrd import check_documented_recording, rrd_matching, rrd_scalars, rrd_views
from helpers.synthetic import synthetic_data, with_robust
from refgov.recording import RecordingError, write_recording
from refgov.recording.data import ACTIVE_KINDS, ACTIVE_SIDES


def _with_rows(n: int = 3):
    """Synthetic data whose active rows are split: the shoulder's torque upper rows take
    half of each update's count (rounded down), the last joint's angle lower rows the
    rest, and the elbow's increment rows none."""
    data = synthetic_data(n, governor=True)
    gov = data.governor
    active = gov.active_constraints
    rows = np.zeros((active.shape[0], n, len(ACTIVE_KINDS), len(ACTIVE_SIDES)), dtype=int)
    rows[:, 0, ACTIVE_KINDS.index("torque"), ACTIVE_SIDES.index("upper")] = active // 2
    rows[:, n - 1, ACTIVE_KINDS.index("angle"), ACTIVE_SIDES.index("lower")] = active - active // 2
    return dataclasses.replace(data, governor=dataclasses.replace(gov, active_rows=rows)), rows


def test_each_active_kind_and_side_is_its_own_series(tmp_path: Path) -> None:
    data, rows = _with_rows()
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    gov = data.governor
    split = {("shoulder", "torque", "upper"), ("wrist", "angle", "lower")}
    check_documented_recording(
        out,
        ["shoulder", "elbow", "wrist"],
        governor=True,
        fallback_kinds=set(gov.fallback_kind),
        active_rows=split,
    )
    for joint, kind, side in split:
        j = ["shoulder", "elbow", "wrist"].index(joint)
        times, values = rrd_scalars(out, f"/governor/active_constraints/{joint}/{kind}_{side}")
        np.testing.assert_allclose(times, gov.t_s, atol=1e-9)
        expected = rows[:, j, ACTIVE_KINDS.index(kind), ACTIVE_SIDES.index(side)]
        np.testing.assert_array_equal(values, expected)
    (view,) = [v for v in rrd_views(out) if v["name"].startswith("active rows")]
    found = rrd_matching(out, view["queries"])
    expected_paths = {f"/governor/active_constraints/{j}/{k}_{s}" for j, k, s in split}
    assert expected_paths | {"/governor/active_constraints"} <= found


def test_without_the_split_only_the_count_is_recorded(tmp_path: Path) -> None:
    data = synthetic_data(2, governor=True)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    paths = rrd_matching(out, ["+ /governor/active_constraints/**"])
    assert paths == {"/governor/active_constraints"}


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda r: r[:, :, :, :1],
            r"governor\.active_rows has shape \(40, 3, 3, 1\), expected "
            r"\(K=40, n=3, kinds=3, sides=2\)",
        ),
        (lambda r: -r, r"governor\.active_rows .*non-negative integers"),
        (lambda r: r + 0.5, r"governor\.active_rows .*non-negative integers"),
        (
            lambda r: r + (np.arange(r.shape[0]) == 4)[:, None, None, None],
            r"governor\.active_rows\[4\] sums to \d+, expected governor\.active_constraints\[4\]=",
        ),
    ],
)
def test_bad_active_rows_are_refused(tmp_path: Path, mutate, message: str) -> None:
    data, rows = _with_rows()
    bad = dataclasses.replace(data.governor, active_rows=mutate(rows.astype(float)))
    out = tmp_path / "run.rrd"
    with pytest.raises(RecordingError, match=message):
        write_recording(out, dataclasses.replace(data, governor=bad))
    assert not out.exists()


def test_the_robust_estimate_has_one_plot_per_unit(tmp_path: Path) -> None:
    data, _ = with_robust(2)
    out = tmp_path / "run.rrd"
    write_recording(out, data)
    plots = [v for v in rrd_views(out) if v["origin"] == "/governor/robust"]
    found = {v["name"]: rrd_matching(out, v["queries"]) for v in plots}
    assert found == {
        "inertia est. (×)": {"/governor/robust/inertia_estimate"},
        "payload est. (kg)": {"/governor/robust/payload_estimate_kg"},
        "vertices kept": {"/governor/robust/members"},
    }
