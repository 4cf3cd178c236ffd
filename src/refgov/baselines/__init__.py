"""Baseline governors that refgov's integrated MPC-NSL governor is compared against.

Each plugs into :func:`refgov.simulation.run` as a ``supervisor=`` factory
(``factory(config, arm, reference)``), acts every Ts like the integrated governor, and
runs on the same torque-saturated plant:

* :func:`conventional` (:mod:`refgov.baselines.conventional_mpc`): the same MPC with
  independent layers, its prediction blind to the PD dynamics;
* :func:`scalar` (:mod:`refgov.baselines.scalar_governor`): the scalar reference
  governor (Bemporad 1998), one step length toward the target per sample;
* :func:`erg` (:mod:`refgov.baselines.explicit_governor`): the explicit reference
  governor (Nicotra and Garone 2018), closed form, on the PD loop's invariant sets
  (:mod:`refgov.invariant`).
"""

from refgov.baselines.conventional_mpc import ConventionalGovernor, conventional
from refgov.baselines.explicit_governor import ErgSettings, ExplicitGovernor, erg
from refgov.baselines.scalar_governor import ScalarGovernor, scalar

__all__ = [
    "ConventionalGovernor",
    "ErgSettings",
    "ExplicitGovernor",
    "ScalarGovernor",
    "conventional",
    "erg",
    "scalar",
]
