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


def test_the_rows_a_qp_gets_are_those_of_the_current_prediction(monkeypatch):
    """Rows are cached within a step; every (G, h) the QP gets equals the rows built
    afresh from the prediction as it is then, after the verification's corrections too
    (a stale cache would re-solve against the uncorrected model)."""
    compared = 0
    rows = Refiner.rows

    def spy(self, prediction, bound):
        nonlocal compared
        G, h = rows(self, prediction, bound)
        self._row_cache.pop(bound.name, None)
        G2, h2 = rows(self, prediction, bound)
        assert np.allclose(G, G2, rtol=0.0, atol=1e-12), bound.name
        assert np.allclose(h, h2, rtol=0.0, atol=1e-12), bound.name
        compared += 1
        return G, h

    monkeypatch.setattr(Refiner, "rows", spy)
    # an elbow swing across its range: torque rows bind and the applied samples are
    # corrected, by the probes of the linearisation and by simulation
    result = run(
        RunConfig(
            "governor-constrained",
            initial_rad=(0.655, -2.601),
            target_rad=(0.49, 3.248),
            duration_s=0.6,
        )
    )
    assert compared >= 20  # the property was exercised
    assert sum(result.supervisor.simulated_log) >= 1  # with corrections among them


def test_the_current_angle_is_never_a_row(monkeypatch):
    """y(0, 0), the joint angle now, is no reference's to change: no joint row (0, 0)
    joins a QP, even with the arm started past its limit (the row alone would make the
    hard QP infeasible at every step until the arm is back)."""
    seen: list[np.ndarray] = []
    output_rows = Refiner.output_rows

    def spy(self, prediction):
        joint = self.working.get("joint")
        seen.append(joint[(joint[:, 0] == 0) & (joint[:, 1] == 0)].copy())
        return output_rows(self, prediction)

    monkeypatch.setattr(Refiner, "output_rows", spy)
    # the shoulder 3.7 mrad past its lower limit, at rest
    run(
        RunConfig(
            "governor-constrained", initial_rad=(-0.44, 0.0), target_rad=(0.5, 1.0), duration_s=0.5
        )
    )
    assert len(seen) >= 10
    assert all(rows.size == 0 for rows in seen), "a joint row on the current angle"
