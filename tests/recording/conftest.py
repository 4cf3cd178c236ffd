"""Runs written by ``save`` that several recording test modules read (each once per
session; treat as read-only)."""

from __future__ import annotations

import pytest

from helpers.runs import SAVED
from refgov.rundir import save
from refgov.simulation import run


@pytest.fixture(scope="session")
def saved(tmp_path_factory):
    """``saved(name)`` -> (RunResult, its recording.rrd) of ``SAVED[name]``."""
    root = tmp_path_factory.mktemp("saved")
    cache: dict[str, tuple] = {}

    def get(name: str):
        if name not in cache:
            with pytest.MonkeyPatch.context() as mp:
                mp.chdir(root)
                result = run(SAVED[name])
            cache[name] = (result, save(result, root / name) / "recording.rrd")
        return cache[name]

    return get


@pytest.fixture(scope="session")
def paper_run(saved):
    """The constrained governor on the paper's step, 1 s: (result, recording.rrd)."""
    return saved("paper")


@pytest.fixture(scope="session")
def panda_run(saved):
    """The constrained governor on the 7-DOF arm, home to its default target, 1 s."""
    return saved("panda")
