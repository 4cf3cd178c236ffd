"""Shared fixtures for the refgov tests.

* Every test runs in its own scratch working directory, so nothing a test triggers
  (MuJoCo's ``MUJOCO_LOG.TXT`` on a warning, the CLI's default ``runs/<scenario>``) can
  land in the repository.
* Every test must leave MuJoCo's process-global control callback as it found it (None);
  a leak fails the test that caused it, not the next one.
* The compiled arm and the paper's 5 s PD step (used by several modules) are computed
  once per session.
"""

from __future__ import annotations

import mujoco
import pytest

from refgov.arm import load_arm
from refgov.simulation import RunConfig, run


@pytest.fixture(autouse=True)
def _scratch_cwd(tmp_path_factory, monkeypatch):
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.fixture(autouse=True)
def _no_callback_leak():
    assert mujoco.get_mjcb_control() is None, "a previous test leaked a control callback"
    yield
    leaked = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(None)
    assert leaked is None, f"test left a MuJoCo control callback installed: {leaked!r}"


@pytest.fixture(scope="session")
def arm():
    """The paper's arm, compiled once (treat as read-only; use ``arm.new_model()``)."""
    return load_arm()


@pytest.fixture(scope="session")
def paper_step(tmp_path_factory):
    """The paper's Sec. 5.1 run: PD alone, step to [1, 1] rad, no torque limit, 5 s."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("paper_step_cwd"))
        result = run(RunConfig("pd-unconstrained"))
    assert mujoco.get_mjcb_control() is None
    return result
