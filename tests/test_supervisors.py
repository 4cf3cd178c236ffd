"""The governor in a loop of one's own: :func:`refgov.supervisors.governor_for` and
``Governor.update`` called every Ts with the measured state, the PD fed its reference:
the same trajectory as :func:`refgov.simulation.run`, bit for bit."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from refgov.arm import load_arm
from refgov.config import RunConfig
from refgov.errors import ConfigError
from refgov.pd import PDGains, PDLayer, PDMode
from refgov.plant import Plant, control_callback
from refgov.simulation import run
from refgov.supervisors import governor_for


def _own_loop(config: RunConfig, steps: int) -> np.ndarray:
    """A plain loop: the plant (a MuJoCo model under the PD), the governor every Ts."""
    arm = load_arm(config.model)
    gov = governor_for(config, arm)
    resolved = gov.settings
    plant = Plant(arm, saturate=True, initial_rad=np.asarray(gov.reference.initial))
    kp, kd = gov.kp, gov.kd
    pd = PDLayer(arm, PDGains(kp, kd), PDMode.PHYSICS)
    substeps = round(resolved.sample_time_s / arm.timestep_s)
    q = np.empty((steps, arm.n))
    with control_callback(plant.pd_callback(pd)):
        for k in range(steps):
            q[k] = plant.q()
            if k % substeps == 0:
                r, qd_ref, qdd_ref = gov.update(k * arm.timestep_s, plant.q(), plant.qd())
                pd.set_reference(r, qd_ref, qdd_ref)
            plant.step()
    assert mujoco.get_mjcb_control() is None  # the loop leaves no callback behind
    return q


@pytest.mark.parametrize(
    "fields",
    [
        {},
        {"target_rad": (0.49, 3.248), "initial_rad": (0.655, -2.601), "work_budget": 6},
        {"model": "panda", "keyframe": "home", "work_budget": 20},
    ],
    ids=["paper", "elbow-swing-budget", "panda-budget"],
)
def test_a_loop_of_ones_own_gives_runs_trajectory(fields):
    config = RunConfig("governor-constrained", duration_s=1.0, **fields)
    expected = run(config)
    q = _own_loop(config, len(expected.t))
    np.testing.assert_array_equal(q, expected.q)


def test_update_takes_a_new_target_and_refuses_a_wrong_one():
    gov = governor_for(RunConfig("governor-constrained"))
    q = np.zeros(2)
    r, _, _ = gov.update(0.0, q, q, target=np.array([0.3, -0.2]))
    assert np.all(gov.reference.positions(np.array([0.0, 1.0])) == [0.3, -0.2])
    assert np.all(np.isfinite(r))
    with pytest.raises(ConfigError, match=r"target \[0.3\]: expected 2 finite angles"):
        gov.update(0.05, q, q, target=np.array([0.3]))


def test_a_scenario_without_the_governor_is_refused():
    with pytest.raises(ConfigError, match="scenario 'pd-saturated' has no MPC-NSL governor"):
        governor_for(RunConfig("pd-saturated"))
