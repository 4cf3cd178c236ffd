"""refgov.config: a RunConfig's own fields are checked when it is made (counts, signs,
finite values, the prediction settings), each error naming the value."""

from __future__ import annotations

import pytest

from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run


def test_wrong_joint_count_is_a_config_error():
    with pytest.raises(ConfigError, match="3 angles"):
        run(RunConfig("pd-unconstrained", target_rad=(1.0, 1.0, 1.0), duration_s=0.1))
    with pytest.raises(ConfigError, match=r"kp=\[1.0, 2.0, 3.0\].*expected 2 values"):
        run(RunConfig("pd-unconstrained", kp=(1.0, 2.0, 3.0), duration_s=0.1))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "nope"},
        {"duration_s": 0.0},
        {"duration_s": -1.0},
        {"duration_s": float("nan")},
        {"target_rad": (1.0, float("inf"))},
        {"reference": "ramp"},
        {"pd_mode": "fast"},
    ],
)
def test_run_config_validation(kwargs):
    with pytest.raises(ConfigError):
        RunConfig(**kwargs)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("prediction", "bogus", "prediction 'bogus': expected 'nsl' or 'point'"),
        ("deadline_ms", -1.0, "deadline -1.0 ms: expected a positive time in ms"),
        ("deadline_ms", float("nan"), "deadline nan ms"),
    ],
)
def test_bad_prediction_settings_are_refused(field, value, match):
    with pytest.raises(ConfigError, match=match):
        RunConfig("governor-constrained", **{field: value})


def test_extra_takes_its_known_keys_and_refuses_others_naming_them():
    """A typo in ``extra`` is an error naming the key and the known keys, never ignored;
    a known key takes a value of its type and range."""
    from refgov.config import EXTRA_KEYS

    config = RunConfig(
        "governor-constrained", extra={"disturbance_gain": 0.1, "closed_form": False}
    )
    assert config.extra == {"disturbance_gain": 0.1, "closed_form": False}
    with pytest.raises(ConfigError, match="'disturbence_gain'") as err:
        RunConfig("governor-constrained", extra={"disturbence_gain": 0.1})
    assert all(key in str(err.value) for key in EXTRA_KEYS)
    with pytest.raises(ConfigError, match="closed_form='no': expected a bool"):
        RunConfig("governor-constrained", extra={"closed_form": "no"})
    with pytest.raises(ConfigError, match=r"disturbance_gain=1.5: expected a number in \[0, 1\]"):
        RunConfig("governor-constrained", extra={"disturbance_gain": 1.5})
