"""refgov: a MuJoCo testbed for predictive reference governors over robot-arm PD loops.

The data flow reads in one direction::

    arm (MJCF) -> plant -> PD layer -> governor (linearise -> build QP -> solve)
        -> recording -> metrics / report

The Python API mirrors the CLI: :func:`refgov.simulation.run` takes the same settings as
``refgov run`` and returns a :class:`refgov.simulation.RunResult`.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("refgov")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
