"""Joint speed limits: the run's (``RunConfig.velocity_limit_rad_s``, ``refgov run
--velocity-limit``) or the model's custom numeric ``refgov_velocity_limit``.

MJCF has no joint speed limit, so a model states one, if at all, as
``<custom><numeric name="refgov_velocity_limit" data="..."/></custom>`` (one value for every
joint or one per joint, rad/s). A run's own value replaces the model's. A joint's limit
may be ``inf`` (no limit on that joint). Without either, a run has no speed limit: no
speed rows in the governor and no ``velocity_violation_rad_s`` in ``metrics.json``.

The governor keeps |qdot_i| within the limit at every physics step of its prediction (a
row per physics step, as the joint and torque rows), and its certification checks every
simulated physics step against it (:mod:`refgov.governor.certify`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from refgov.arm import Arm
from refgov.errors import ConfigError, ModelError

__all__ = ["VELOCITY_NUMERIC", "check_velocity_given", "velocity_limits"]

VELOCITY_NUMERIC = "refgov_velocity_limit"
"""The model's custom numeric that states its joint speed limits, rad/s."""


def check_velocity_given(values: object) -> tuple[float, ...] | None:
    """A run's speed limit as a tuple of positive rad/s values (``inf``: none on that
    joint); None when none is given.

    Raises:
        ConfigError: not a sequence of positive numbers.
    """
    if values is None:
        return None
    try:
        out = tuple(float(v) for v in values)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ConfigError(
            f"velocity_limit_rad_s={values!r}: expected one speed limit in rad/s for all "
            "joints or one per joint"
        ) from None
    if not out or not all(v > 0 for v in out):  # nan fails too
        raise ConfigError(
            f"velocity_limit_rad_s={values!r}: expected positive speed limits in rad/s"
        )
    return out


def _per_joint(values: Sequence[float], arm: Arm, what: str) -> tuple[float, ...]:
    if len(values) == 1:
        return (float(values[0]),) * arm.n
    if len(values) == arm.n:
        return tuple(float(v) for v in values)
    raise ConfigError(
        f"{what} {list(values)}: {len(values)} values, expected one speed limit in rad/s for "
        f"all joints or {arm.n} (one per joint: {', '.join(arm.joint_names)})"
    )


def velocity_limits(arm: Arm, given: Sequence[float] | None) -> tuple[float, ...] | None:
    """Each joint's speed limit in rad/s: ``given`` (one value or one per joint), else
    the model's ``refgov_velocity_limit``, else None (no speed limit).

    Raises:
        ConfigError: ``given`` has the wrong count.
        ModelError: the model's numeric has the wrong count or a value that is not
            positive.
    """
    if given is not None:
        return _per_joint(check_velocity_given(given) or (), arm, "velocity limit")
    data = arm.numeric(VELOCITY_NUMERIC)
    if data is None:
        return None
    if data.size not in (1, arm.n) or not np.all(data > 0):
        raise ModelError(
            f"custom numeric {VELOCITY_NUMERIC!r} of {arm.path.name} = {data.tolist()}: "
            f"expected 1 or {arm.n} positive speed limits in rad/s"
        )
    return _per_joint(data.tolist(), arm, f"custom numeric {VELOCITY_NUMERIC!r}")
