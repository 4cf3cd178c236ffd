"""The shipped sweep specs as hypothesis strategies: the property tests draw their
motions and plants from the same ``[vary]`` keys that ``refgov sweep`` draws from
(``tools/studies/*.toml``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import strategies as st

STUDIES = Path(__file__).resolve().parents[2] / "tools" / "studies"
"""The shipped sweep specs (``refgov sweep tools/studies/battery.toml``)."""


def study(name: str):
    """A shipped sweep spec, parsed and checked."""
    from refgov.sweep.spec import load_spec

    return load_spec(STUDIES / f"{name}.toml")


def strategy(dist):
    """A hypothesis strategy of a sweep spec's ``[vary]`` key, drawing ``{field: value}``
    from the same support: a uniform over its bounds (per joint), a choice among its
    values, a mixture's component by its (whole-number) weights, then its fields."""
    if dist.kind == "mixture":
        weights = [c.weight for c in dist.components]
        assert all(w == int(w) for w in weights), f"{dist.field}: whole-number weights"
        picks = [k for k, w in enumerate(weights) for _ in range(int(w))]

        @st.composite
        def mixture(draw):
            component = dist.components[draw(st.sampled_from(picks))]
            out = {}
            for d in component.fields:
                out.update(draw(strategy(d)))
            return out

        return mixture()
    if dist.kind in ("choice", "grid"):
        return st.sampled_from(dist.values).map(lambda v: {dist.field: v})
    assert dist.kind == "uniform", f"{dist.field}: no strategy for a {dist.kind}"
    if dist.per_joint:
        floats = [st.floats(float(a), float(b)) for a, b in zip(dist.a, dist.b, strict=True)]
        return st.tuples(*floats).map(lambda v: {dist.field: v})
    return st.floats(float(dist.a), float(dist.b)).map(lambda v: {dist.field: v})


def spec_strategy(spec, keys=None):
    """``{field: value}`` over the spec's random ``[vary]`` keys (or only ``keys``)."""
    chosen = [d for d in spec.vary if keys is None or d.field in keys]

    @st.composite
    def values(draw):
        out = {}
        for d in chosen:
            out.update(draw(strategy(d)))
        return out

    return values()


def motions():
    """(initial, target) on the paper's arm, from the battery's ``[vary.motion]``
    (``tools/studies/battery.toml``: the motions ``refgov sweep`` draws there): starts
    uniform over the ranges inside the governor's 1 mrad back-off, targets up to 0.3 rad
    beyond them; one in three an elbow swing from one side of its range (|q2| in
    [2.5, 2.9]) to the other."""
    return spec_strategy(study("battery"), ["motion"]).map(
        lambda v: (v["initial_rad"], v["target_rad"])
    )


def home_targets(arm):
    """Targets for ``arm`` from its ``home`` keyframe: each joint uniform over its range,
    clipped to +-pi (the shipped arms' random-target draws)."""
    lo = np.maximum(arm.joint_limits_rad[:, 0], -np.pi)
    hi = np.minimum(arm.joint_limits_rad[:, 1], np.pi)
    return st.tuples(*(st.floats(float(a), float(b)) for a, b in zip(lo, hi, strict=True)))
