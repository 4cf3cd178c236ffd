"""A run in a scratch working directory, for fixtures wider than one test (the per-test
scratch directory of ``conftest.py`` is not in force there), and the runs the recording
tests read (``tests/recording/conftest.py``)."""

from __future__ import annotations

import mujoco
import pytest

from refgov.simulation import RunConfig, run


def run_in_scratch(tmp_path_factory, config: RunConfig, **kwargs):
    """``run(config, **kwargs)`` with the working directory a fresh scratch folder."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("run_cwd"))
        result = run(config, **kwargs)
    assert mujoco.get_mjcb_control() is None
    return result


NOISY_SET = "inertia=0.7:1.3,payload=0:1,noise_q=0.001,noise_qd=0.01"
"""The uncertainty set of the robust run under noise."""

SAVED = {
    "paper": RunConfig("governor-constrained", duration_s=1.0),
    "panda": RunConfig("governor-constrained", model="panda", duration_s=1.0),
    "robust": RunConfig(
        "governor-constrained",
        duration_s=1.0,
        robust=NOISY_SET,
        noise_q_rad=1e-3,
        noise_qd_rad_s=1e-2,
    ),
}
"""The paper's step, the Panda's default motion and the robust governor under noise, 1 s
each."""


UNCERTAINTY_SET = "inertia=0.7:1.3,payload=0:1,noise_q=5e-4"
"""The robust battery's uncertainty set (``tools/studies/robust_battery.toml``)."""
