"""The mixture draw kind of a sweep spec (refgov.sweep.draws): weights, one column per
component name and field, the same component's fields drawn together, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from refgov.errors import ConfigError
from refgov.sweep.spec import parse_spec

MIXTURE = """
name = "m"
cases = 3000
seed = 2

[base]
scenario = "pd-saturated"
duration_s = 0.05

[vary]
payload_kg = { uniform = [0.0, 1.0] }

[[vary.pose.mixture]]
name = "low"
weight = 3
initial_rad = { uniform = [[-0.4, -2.9], [0.0, -2.5]] }
target_rad = { choice = [[0.0, 0.0]] }

[[vary.pose.mixture]]
name = "high"
target_rad = { choice = [[1.0, 2.0], [0.5, 1.0]] }
initial_rad = { uniform = [[0.5, 2.5], [1.0, 2.9]] }
"""


def test_a_mixture_draws_a_component_by_weight_and_its_fields_together() -> None:
    spec = parse_spec(MIXTURE)
    assert spec.varied == ("payload_kg", "pose", "initial_rad", "target_rad")
    cases = [spec.case(i) for i in range(spec.n_cases)]
    names = [c.columns["pose"] for c in cases]
    share = names.count("low") / len(names)
    assert abs(share - 0.75) < 4 * np.sqrt(0.75 * 0.25 / len(names))
    for c in cases:
        q = np.array(c.config["initial_rad"])
        if c.columns["pose"] == "low":
            assert np.all(q >= [-0.4, -2.9]) and np.all(q <= [0.0, -2.5])
            assert c.config["target_rad"] == (0.0, 0.0)
        else:
            assert np.all(q >= [0.5, 2.5]) and np.all(q <= [1.0, 2.9])
            assert c.config["target_rad"] in ((1.0, 2.0), (0.5, 1.0))
        assert "pose" not in c.config  # a column, not a RunConfig field
        assert c.columns["initial_rad"] == list(c.config["initial_rad"])
    assert parse_spec(MIXTURE).case(17) == cases[17]  # same spec, same case


BAD_MIXTURES = [
    ("[[vary.pose.mixture]]\nname = 'a'\n", "at least one RunConfig field"),
    ("[[vary.pose.mixture]]\nfoo = { uniform = [0, 1] }\n", "vary.pose[1].foo"),
    ("[[vary.pose.mixture]]\nweight = 0\npayload_kg = { uniform = [0, 1] }\n", "weight"),
    ("[[vary.pose.mixture]]\npayload_kg = { grid = [0, 1] }\n", "vary.pose[1].payload_kg"),
    (
        "[[vary.pose.mixture]]\npayload_kg = { uniform = [0, 1] }\n"
        "[[vary.pose.mixture]]\nduration_s = { uniform = [0.1, 1] }\n",
        "expected the fields of every component alike",
    ),
    (
        "[[vary.pose.mixture]]\nname = 'a'\npayload_kg = { uniform = [0, 1] }\n"
        "[[vary.pose.mixture]]\nname = 'a'\npayload_kg = { uniform = [0, 1] }\n",
        "distinct names",
    ),
    (
        "[vary]\npayload_kg = { uniform = [0, 1] }\n[[vary.pose.mixture]]\n"
        "payload_kg = { uniform = [0, 1] }\n",
        "also drawn by vary.payload_kg",
    ),
    ("[[vary.payload_kg.mixture]]\npayload_kg = { uniform = [0, 1] }\n", "names its column"),
    ("[[vary.pose.mixture]]\npayload_kg = { uniform = [0, -1] }\n", "vary.pose[1].payload_kg"),
    ("[[vary.pose.mixture]]\npayload_kg = { choice = [-1.0] }\n", "vary.pose[1] = "),
    (
        "[[vary.pose.mixture]]\ntarget_rad = { uniform = [[0, 0], [1, 1]] }\n"
        "[[vary.pose.mixture]]\ntarget_rad = { choice = [1.0] }\n",
        "different types or shapes",
    ),
]


@pytest.mark.parametrize(("tail", "key"), BAD_MIXTURES)
def test_a_bad_mixture_names_its_key(tail, key) -> None:
    with pytest.raises(ConfigError) as info:
        parse_spec('name = "m"\n[base]\nscenario = "pd-saturated"\n' + tail)
    message = str(info.value)
    assert key in message and "\n" not in message, message
