"""Fixtures shared by the governor's test modules: the paper's governor runs (each run
once per session), the linearisation of the paper's arm, seeded predictions and the
terminal sets of three arms."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.governor import random_states
from helpers.paper import KD, KP
from helpers.runs import run_in_scratch
from refgov.arm import load_arm
from refgov.governor.linearization import Linearizer
from refgov.governor.prediction import predict
from refgov.governor.terminal import TerminalSet
from refgov.simulation import RunConfig


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """``runs(scenario, target, initial, duration)`` -> RunResult, each computed once
    (treat as read-only)."""
    cache: dict[tuple, object] = {}

    def get(scenario, target=(1.0, 1.0), initial=(0.0, 0.0), duration=5.0):
        key = (scenario, tuple(target), tuple(initial), float(duration))
        if key not in cache:
            cache[key] = run_in_scratch(
                tmp_path_factory,
                RunConfig(
                    scenario,
                    target_rad=tuple(target),
                    initial_rad=tuple(initial),
                    duration_s=duration,
                ),
            )
        return cache[key]

    return get


@pytest.fixture(scope="module")
def linearizer(arm):
    """The paper arm's closed-loop linearisation with the paper's gains."""
    return Linearizer(arm, KP, KD)


@pytest.fixture(scope="module")
def prediction_cases(arm, linearizer):
    """Seeded (prediction, lin, x0, z, v) at a few states, Np = 60, Nu = 4, m = 50."""
    rng = np.random.default_rng(21)
    cases = []
    for k, (x, r) in enumerate(random_states(arm, seed=20, count=4)):
        lin = linearizer.linearize(x, r)
        v = np.zeros(4) if k == 0 else rng.normal(size=4) * 1e-3
        p = predict(lin, x0=x, r_prev=r, v=v, substeps=50, horizon=60, control_horizon=4)
        z = rng.uniform(-0.3, 0.3, 8)
        cases.append((p, lin, x, z, v))
    return cases


TERMINAL_ARMS = {
    "two_link_arm": (KP, KD),
    "ur5e": (np.full(6, 100.0), np.full(6, 20.0)),
    "panda": (np.full(7, 100.0), np.full(7, 20.0)),
}
"""The arms of the terminal-set and certification tests, with their PD gains."""


@pytest.fixture(scope="module", params=list(TERMINAL_ARMS))
def terminal_setup(request):
    """(arm, kp, kd, its TerminalSet) on each of ``TERMINAL_ARMS``."""
    arm = load_arm(request.param)
    kp, kd = TERMINAL_ARMS[request.param]
    return arm, kp, kd, TerminalSet(arm, kp, kd)
