"""refgov.validation: a start beyond a limit MuJoCo enforces is refused (a start on it is
allowed), and a governor run on an integrator it cannot linearise is refused in one line."""

from __future__ import annotations

import pytest

from helpers.models import CONTINUOUS, write_model
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run


def test_start_beyond_an_enforced_limit_is_refused_on_the_limit_allowed():
    with pytest.raises(
        ConfigError, match=r"joint4 = 0 rad is beyond its range \[-3.0718, -0.0698\]"
    ):
        run(RunConfig("pd-saturated", model="panda", initial_rad=(0.0,) * 7, duration_s=0.1))
    on_limit = (0.0, 0.0, 0.0, -0.0698, 0.0, 1.0, 0.0)
    result = run(
        RunConfig(
            "pd-saturated", model="panda", initial_rad=on_limit, target_rad=on_limit, duration_s=0.1
        )
    )
    assert result.q[0, 3] == -0.0698


def test_rk4_governor_run_is_refused_with_one_line(tmp_path):
    path = write_model(tmp_path, "rk4.xml", CONTINUOUS.format(integrator="RK4"))
    with pytest.raises(
        ConfigError, match=r"integrator RK4 of rk4.xml.*Euler, implicit, implicitfast"
    ):
        run(
            RunConfig(
                "governor-constrained", model=str(path), target_rad=(1, 1), initial_rad=(0, 0)
            )
        )
