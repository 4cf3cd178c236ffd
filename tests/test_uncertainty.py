"""refgov.uncertainty: the uncertainty set reads back from its text, and a bad set raises
naming the part it cannot take."""

from __future__ import annotations

import pytest

from refgov.errors import ConfigError
from refgov.simulation import RunConfig
from refgov.uncertainty import UncertaintySet


def test_the_set_reads_back_from_its_text():
    s = UncertaintySet.parse("inertia=0.8:1.2, payload=0:0.5,noise_q=1e-3,noise_qd=0.01")
    assert s == UncertaintySet((0.8, 1.2), (0.0, 0.5), 1e-3, 0.01)
    assert UncertaintySet.parse(s.text()) == s
    assert UncertaintySet.coerce(s.to_dict()) == s
    assert UncertaintySet.coerce({"inertia": (0.9, 1.1)}) == UncertaintySet((0.9, 1.1))
    assert sorted(s.vertices()) == [(0.8, 0.0), (0.8, 0.5), (1.2, 0.0), (1.2, 0.5)]
    # the nominal (1, 0) is predicted anyway: a corner on it is not a vertex
    assert UncertaintySet.parse("inertia=1:1.3").vertices() == [(1.3, 0.0)]


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("inertia=1.3:0.7", "inertia=1.3:0.7"),
        ("payload=-1:1", "payload=-1:1"),
        ("friction=1:2", "friction=1:2"),
        ("inertia=0:1", "inertia=0:1"),
        ("inertia=a:b", "inertia='a:b'"),
        ("noise_q=-1e-3", "noise_q=-0.001"),
        ("inertia=0.7:1.3,inertia=0.8:1.2", "inertia given twice"),
        ("", "''"),
    ],
)
def test_a_bad_set_raises_naming_it(text, named):
    with pytest.raises(ConfigError, match="robust") as info:
        RunConfig("governor-constrained", robust=text)
    assert named in str(info.value)
