"""Peer (baseline) governors: refgov's governor problem solved as a full nonlinear program.

* :class:`~refgov.peers.nmpc.CasadiNMPC`: CasADi + IPOPT (the engine behind do-mpc),
  multiple shooting at the sample level.
* :class:`~refgov.peers.slsqp.SlsqpNMPC`: scipy's SLSQP (fmincon's analogue, which the
  paper used), single shooting with exact CasADi derivatives.

Both are supervisors for :func:`refgov.simulation.run`::

    from refgov.simulation import RunConfig, run
    from refgov.peers import casadi_nmpc
    result = run(RunConfig("governor-constrained"), supervisor=casadi_nmpc)

Settings come from the RunConfig (Ts, Np, Nu, psi, lambda, Kp, Kd; ``max_increment_rad``,
0.5 rad when None). Advanced keys of ``config.extra``: ``peer_joint_rows`` ("physics",
default, or "sample"), ``peer_implicit_damping`` (False; True models MuJoCo's implicit
damping in the state update), ``peer_max_iter`` (200).

casadi is imported lazily: ``import refgov.peers`` works without it, and the factories
raise :class:`refgov.errors.ConfigError` naming the ``peers`` extra when it is missing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from refgov.errors import ConfigError

if TYPE_CHECKING:
    from refgov.arm import Arm
    from refgov.config import RunConfig
    from refgov.peers.nmpc import CasadiNMPC
    from refgov.peers.slsqp import SlsqpNMPC
    from refgov.reference import Reference

__all__ = ["casadi_nmpc", "slsqp_nmpc"]

_MISSING = "the peer governors need casadi: install the peers extra: pip install -e '.[peers]'"


def _require_casadi() -> None:
    try:
        import casadi  # noqa: F401
    except ImportError as exc:
        raise ConfigError(_MISSING) from exc


def casadi_nmpc(config: RunConfig, arm: Arm, reference: Reference) -> CasadiNMPC:
    """The CasADi/IPOPT peer for ``config`` on ``arm`` (a ``run(..., supervisor=)`` factory)."""
    _require_casadi()
    from refgov.peers.model import PeerSettings
    from refgov.peers.nmpc import CasadiNMPC

    return CasadiNMPC(arm, reference, PeerSettings.from_config(config, arm))


def slsqp_nmpc(config: RunConfig, arm: Arm, reference: Reference) -> SlsqpNMPC:
    """The scipy-SLSQP peer for ``config`` on ``arm`` (a ``run(..., supervisor=)`` factory)."""
    _require_casadi()
    from refgov.peers.model import PeerSettings
    from refgov.peers.slsqp import SlsqpNMPC

    return SlsqpNMPC(arm, reference, PeerSettings.from_config(config, arm))
