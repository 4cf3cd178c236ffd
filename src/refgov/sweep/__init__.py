"""Monte Carlo sweeps: thousands of runs of one spec, on local cores or a Dask cluster.

``spec`` (the TOML spec and its draws) -> ``runner`` (``backends``: local processes or a
Dask client, each running ``case``; the ``journal``) -> ``results`` (the Parquet table)
-> ``report`` (summary and figures; ``command`` reproduces a case). Only ``refgov.cli``
imports this package; it uses the public API (``RunConfig``, ``run``, ``rundir``).
"""
