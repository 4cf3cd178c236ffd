"""The named scenarios of the paper (Sec. 5) that ``refgov run`` accepts."""

from __future__ import annotations

from dataclasses import dataclass

from refgov.errors import ConfigError


@dataclass(frozen=True)
class Scenario:
    """A scenario: which supervisor shapes the PD's reference, and whether torque saturates.

    Attributes:
        name: the CLI name.
        governor: ``None`` (the reference is the desired trajectory itself),
            ``"unconstrained"`` or ``"constrained"`` (the MPC-NSL governor), or ``"erg"``
            (the explicit reference governor, :mod:`refgov.baselines.explicit_governor`).
        saturate: whether the plant clamps torque at the model's limits.
        description: one line for ``refgov scenarios``.
    """

    name: str
    governor: str | None
    saturate: bool
    description: str


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("pd-unconstrained", None, False, "paper 5.1: PD alone, no torque limit"),
        Scenario("pd-saturated", None, True, "paper 5.2: PD alone, torque-saturated plant"),
        Scenario(
            "governor-unconstrained",
            "unconstrained",
            False,
            "paper 5.3: MPC-NSL governor without constraints, no torque limit",
        ),
        Scenario(
            "governor-constrained",
            "constrained",
            True,
            "paper 5.4: MPC-NSL governor with joint and torque constraints, saturated plant",
        ),
        Scenario(
            "erg",
            "erg",
            True,
            "explicit reference governor (closed form, invariant sets), saturated plant",
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """Look a scenario up by its CLI name."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}: expected one of {', '.join(SCENARIOS)}"
        ) from None
