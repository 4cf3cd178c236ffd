"""The governor's working set (refgov.governor.refinement): what a step carries to the
next one.

After each applied plan the rows that bind it (slack at most ``ACTIVE_TOL``) are carried
to the next step one sample earlier, the tightest row of each (sample, column) only, so
that the next QP starts where this one ended and the set stays bounded (an arm resting on
a limit binds a new physics step of every sample at every step).
"""

from __future__ import annotations

import numpy as np

from refgov.governor.refinement import ACTIVE_TOL, Refiner
from refgov.simulation import RunConfig, run


def test_binding_rows_are_carried_one_sample_on_the_tightest_per_sample_and_column(
    monkeypatch,
):
    calls: list[tuple[dict, dict[str, np.ndarray]]] = []
    keep_active = Refiner.keep_active

    def spy(self, prediction, z):
        slack = {}
        for bound in self.bounds:
            rows = self.working.get(bound.name)
            if rows.size:
                G, h = self.rows(prediction, bound)
                slack[bound.name] = (rows.copy(), h - G @ z)
        active = keep_active(self, prediction, z)
        carried = {name: rows.copy() for name, rows in self.working.rows.items()}
        calls.append((slack, carried))
        return active

    monkeypatch.setattr(Refiner, "keep_active", spy)
    # the elbow driven into its upper limit: torque and joint rows bind in the transient
    run(RunConfig("governor-constrained", target_rad=(1.0, 3.1), duration_s=1.0))

    binding_steps = 0
    for slack, carried in calls:
        expected: dict[str, set[tuple[int, int, int]]] = {}
        for name, (rows, s) in slack.items():
            tightest: dict[tuple[int, int], tuple[float, int]] = {}
            for (i, j, col), value in zip(rows.tolist(), s.tolist(), strict=True):
                if (i, col) not in tightest or value < tightest[(i, col)][0]:
                    tightest[(i, col)] = (value, j)
            for (i, col), (value, j) in tightest.items():
                # a binding row of sample i >= 1 becomes sample i - 1's; the next step's
                # current angle (joint row (0, 0)) is no row: no reference changes it
                if value <= ACTIVE_TOL and i >= 1 and not (name == "joint" and (i, j) == (1, 0)):
                    expected.setdefault(name, set()).add((i - 1, j, col))
        binding_steps += bool(expected)
        for name, rows in carried.items():
            pairs = [(i, col) for i, _, col in rows.tolist()]
            assert len(pairs) == len(set(pairs)), f"two {name} rows of one (sample, column)"
            missing = expected.get(name, set()) - set(map(tuple, rows.tolist()))
            assert not missing, f"binding {name} rows not carried: {sorted(missing)}"
        assert set(expected) <= set(carried), (set(expected), set(carried))
    assert binding_steps >= 10  # the property was exercised (measured: all 20 steps)
