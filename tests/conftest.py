"""Shared fixtures for the refgov tests.

* Every test runs in its own scratch working directory, so nothing a test triggers
  (MuJoCo's ``MUJOCO_LOG.TXT`` on a warning, the CLI's default ``runs/<scenario>``) can
  land in the repository.
* Every test must leave MuJoCo's process-global control callback as it found it (None);
  a leak fails the test that caused it, not the next one.
* The compiled arm and the paper's 5 s PD step (used by several modules) are computed
  once per session.
* Hypothesis runs derandomized (profile ``refgov``: the same examples every run, no
  deadline, no example database); each test keeps its own ``max_examples``. For a
  random exploration: ``python -m pytest --hypothesis-profile=explore``.
* The slow group (``@pytest.mark.slow``: long random-motion properties, the robust
  batteries, end-to-end sweeps, compare and the peers) is left out of the default run
  (pyproject's ``addopts``); ``python -m pytest -m slow`` runs it, ``-m ""`` everything.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import pytest
from hypothesis import settings

from helpers.models import THREE_LINK, write_model
from helpers.runs import run_in_scratch
from refgov.arm import load_arm
from refgov.simulation import RunConfig

settings.register_profile("refgov", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("refgov")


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
    return run_in_scratch(tmp_path_factory, RunConfig("pd-unconstrained"))


@pytest.fixture(scope="session")
def three_link_model(tmp_path_factory) -> Path:
    """Three links in a vertical plane under gravity (``helpers.models.THREE_LINK``)."""
    return write_model(tmp_path_factory.mktemp("arm"), "three_link.xml", THREE_LINK)
