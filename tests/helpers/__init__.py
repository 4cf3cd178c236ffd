"""Helpers shared by the test modules (``tests/`` is on the path: ``from helpers.paper import KP``).

* :mod:`helpers.paper`: the paper's arm written out literally (constants, M(q), N(q, qdot));
* :mod:`helpers.checks`: the limit checks of a run and their tolerances, one name per meaning;
* :mod:`helpers.dynamics`: M(q) as MuJoCo computes it;
* :mod:`helpers.models`: the model files and MJCF texts several modules share;
* :mod:`helpers.motions`: the shipped sweep specs as hypothesis strategies (the motions
  ``refgov sweep`` draws are the ones the property tests draw);
* :mod:`helpers.governor`: a governor with its QP solve replaced, seeded states;
* :mod:`helpers.runs`: a run in a scratch working directory (for module fixtures);
* :mod:`helpers.cli`: ``refgov`` in-process;
* :mod:`helpers.rrd`: the rerun CLI and what an ``.rrd`` file holds;
* :mod:`helpers.synthetic`: synthetic recording data (no simulation).
"""
